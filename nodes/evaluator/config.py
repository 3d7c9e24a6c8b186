"""Settings of the 3D MOT evaluation and the per-class rules of the KITTI tracking benchmark."""

from __future__ import annotations

from dataclasses import dataclass, replace

# KITTI tracking object types (lower case). Result files may only use the non-DontCare ones.
KITTI_TYPES = ("car", "van", "truck", "pedestrian", "person_sitting", "cyclist", "tram", "misc", "dontcare")
DONTCARE = "dontcare"


@dataclass(frozen=True)
class ClassSpec:
    """Which object types an evaluated class loads, and which of them are only a neighbouring class
    (loaded so that they neither count as misses nor as false positives, but never scored)."""

    name: str  # lower case: the key of the output dict
    types: tuple[str, ...]
    neighbours: tuple[str, ...]


CLASS_SPECS = {
    "car": ClassSpec("car", ("car", "van"), ("van",)),
    "pedestrian": ClassSpec("pedestrian", ("pedestrian", "person_sitting"), ("person_sitting",)),
    "cyclist": ClassSpec("cyclist", ("cyclist",), ()),
}


@dataclass(frozen=True)
class EvalConfig:
    """How to evaluate. `EvalConfig.reference(...)` reproduces the AB3DMOT/KITTI script exactly;
    the default instance fixes the flaws listed below (the README's evaluator section has their measured effects)."""

    iou: str = "3d"  # "3d": 3D IoU of the boxes; "2d": IoU of the 2D image boxes
    min_overlap: float = 0.25  # a pair may match when IoU >= this (0.25 / 0.5 / 0.7 in 3D, 0.5 in 2D)
    min_height: float = 25.0  # unmatched results with a 2D box height <= this (px) are ignored
    max_occlusion: int = 2  # ground truth with a larger occlusion level is ignored
    max_truncation: int = 0  # ground truth with a larger truncation level is ignored
    dontcare_overlap: float = (
        0.5  # unmatched results covering more than this of their own 2D area with a DontCare region are ignored
    )
    recall_points: int = 40  # sAMOTA / AMOTA / AMOTP integrate over recall targets 1/40 ... 40/40
    # --- flaws of the original script, True = reproduce it ---
    sticky_matched: bool = False  # a result box matched in ANY earlier pass is never ignored again
    reaverage_scores: bool = False  # each pass re-averages the track means left by the previous pass (float drift)
    ignored_tp_counted: bool = False  # TP (precision, recall, MOTP, recall grid) includes matched ignored ground truth
    accumulated_recall_targets: bool = False  # recall targets built by adding 1/40 repeatedly (float drift)
    skip_class_without_results: bool = False  # a class with no result track is left out of the output
    undefined_as_script: bool = (
        False  # 0/0 ratios are 0 and MOTA/MODA/sMOTA without ground truth -inf (else None: undefined)
    )
    seqmap_extra_frame: bool = (
        False  # a sequence of N frames counts N + 1 frames in FAR and MODP (seqmap read as last index)
    )

    @property
    def mode(self) -> str:
        """ "reference", "default", or "custom" for any other mix of the flags."""
        if self == EvalConfig.reference(self.iou, self.min_overlap):
            return "reference"
        return "default" if self == EvalConfig.for_iou(self.iou, self.min_overlap) else "custom"

    @staticmethod
    def reference(iou: str = "3d", min_overlap: float | None = None) -> EvalConfig:
        """The original AB3DMOT KITTI evaluation, flaws included."""
        return replace(
            EvalConfig.for_iou(iou, min_overlap),
            sticky_matched=True,
            reaverage_scores=True,
            ignored_tp_counted=True,
            accumulated_recall_targets=True,
            skip_class_without_results=True,
            undefined_as_script=True,
            seqmap_extra_frame=True,
        )

    @staticmethod
    def for_iou(iou: str = "3d", min_overlap: float | None = None) -> EvalConfig:
        """Default-mode settings for an IoU kind; `min_overlap` None = 0.25 for 3D, 0.5 for 2D."""
        if iou not in ("3d", "2d"):
            raise ValueError(f"iou must be '3d' or '2d', got {iou!r}")
        if min_overlap is None:
            min_overlap = 0.25 if iou == "3d" else 0.5
        if not 0.0 < min_overlap <= 1.0:
            raise ValueError(f"the IoU threshold must be in (0, 1], got {min_overlap}")
        return EvalConfig(iou=iou, min_overlap=float(min_overlap))

    @staticmethod
    def from_mode(mode: str, iou: str = "3d", min_overlap: float | None = None) -> EvalConfig:
        if mode == "reference":
            return EvalConfig.reference(iou, min_overlap)
        if mode == "default":
            return EvalConfig.for_iou(iou, min_overlap)
        raise ValueError(f"mode must be 'default' or 'reference', got {mode!r}")
