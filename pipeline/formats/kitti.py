"""KITTI tracking formats: labels / results, calibration, AB3DMOT detection files, pose files.

Readers return column arrays and raise `InputError` naming file and line for malformed input.
Writers write to a temporary file and rename it, so a failed write leaves nothing half written.
Limits that keep a typo from costing all the memory: frames below MAX_FRAMES (a label frame of
9e9 would make a sequence of 9e9 frames), track ids integers below 2^53 (exact as the float a
row is parsed into).

Frames. KITTI boxes live in the rectified camera frame (x right, y down, z forward) as
`h w l x y z ry` with (x, y, z) the centre of the bottom face and `ry` the yaw about y.
mot3d's algorithms use the *ego frame* (x forward, y left, z up) with boxes as
`x y z l w h yaw`, (x, y, z) the geometric centre and yaw about z (0 = facing x).
`kitti_to_ego_boxes` / `ego_to_kitti_boxes` convert between the two exactly (an axis
permutation, no calibration involved).
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.errors import InputError
from pipeline.formats.text import read_text

# ego = CAM_TO_EGO @ cam   (x_e = z_c, y_e = -x_c, z_e = -y_c)
CAM_TO_EGO = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])

DETECTION_COLUMNS = ("frame", "type", "x1", "y1", "x2", "y2", "score", "h", "w", "l", "x", "y", "z", "ry", "alpha")
DETECTION_TYPES = {1: "Pedestrian", 2: "Car", 3: "Cyclist"}
DETECTION_TYPE_IDS = {name: code for code, name in DETECTION_TYPES.items()}
LABEL_FIELDS = 17  # frame id type truncated occluded alpha x1 y1 x2 y2 h w l x y z ry
RESULT_FIELDS = 18  # label fields + score
# KITTI tracking's (most common) left colour image size; the calibration files do not give it
KITTI_IMAGE_SIZE = (1242, 375)  # width, height in pixels
NO_BBOX2D, NO_ALPHA = -1.0, -10.0  # what a result row without a 2D box / observation angle holds
MAX_FRAMES = 1_000_000  # frames of a sequence (28 h at 10 Hz; KITTI's longest has 1,176)
MAX_TRACK_ID = 2**53  # larger integers are not exact once parsed as a float
ROTATION_TOLERANCE = 1e-3  # max |R^T R - I| and |det R - 1| of a pose's rotation (printed poses: ~1e-6)


def wrap_angle(a):
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def kitti_heading(yaw):
    """KITTI's camera heading ry = -yaw - pi/2 of an ego yaw, wrapped to [-pi, pi); the map is its
    own inverse (the ego yaw of a camera heading). Plain arithmetic, for arrays here and compiled
    for the tracker's steps (`nodes.tracker.steps.kitti_heading`), with the same result."""
    return (-yaw - np.pi / 2 + np.pi) % (2 * np.pi) - np.pi


def kitti_to_ego_boxes(hwl: np.ndarray, xyz: np.ndarray, ry: np.ndarray) -> np.ndarray:
    """KITTI camera boxes (h w l, bottom-centre x y z, ry) -> ego boxes (N, 7) `x y z l w h yaw`."""
    hwl = np.asarray(hwl, dtype=float).reshape(-1, 3)
    xyz = np.asarray(xyz, dtype=float).reshape(-1, 3)
    out = np.empty((len(hwl), 7))
    out[:, 0] = xyz[:, 2]
    out[:, 1] = -xyz[:, 0]
    out[:, 2] = -xyz[:, 1] + hwl[:, 0] / 2.0
    out[:, 3] = hwl[:, 2]
    out[:, 4] = hwl[:, 1]
    out[:, 5] = hwl[:, 0]
    out[:, 6] = kitti_heading(np.asarray(ry, dtype=float).reshape(-1))
    return out


def ego_to_kitti_boxes(boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ego boxes (N, 7) -> (hwl, bottom-centre xyz, ry in [-pi, pi)) in the KITTI camera frame."""
    boxes = np.asarray(boxes, dtype=float).reshape(-1, 7)
    hwl = boxes[:, [5, 4, 3]].copy()
    xyz = np.stack([-boxes[:, 1], -(boxes[:, 2] - boxes[:, 5] / 2.0), boxes[:, 0]], axis=1)
    ry = kitti_heading(boxes[:, 6])
    return hwl, xyz, ry


# ----------------------------------------------------------------------------------------------
# Tracking labels and results


@dataclass
class TrackingTable:
    """Rows of a KITTI tracking label file (17 fields) or result file (18 fields, + score)."""

    path: str
    line: np.ndarray  # 1-based source line of each row
    frame: np.ndarray
    track_id: np.ndarray
    obj_type: np.ndarray  # str, as written (e.g. "Car", "DontCare")
    truncated: np.ndarray
    occluded: np.ndarray
    alpha: np.ndarray
    bbox2d: np.ndarray  # (N, 4) x1 y1 x2 y2 in pixels
    hwl: np.ndarray  # (N, 3)
    xyz: np.ndarray  # (N, 3) bottom centre, camera frame
    ry: np.ndarray
    score: np.ndarray  # nan for labels

    def __len__(self) -> int:
        return len(self.frame)

    def select(self, mask: np.ndarray) -> TrackingTable:
        return TrackingTable(self.path, *(getattr(self, f)[mask] for f in _TABLE_COLUMNS))


_TABLE_COLUMNS = (
    "line",
    "frame",
    "track_id",
    "obj_type",
    "truncated",
    "occluded",
    "alpha",
    "bbox2d",
    "hwl",
    "xyz",
    "ry",
    "score",
)


def read_tracking_file(path: str | os.PathLike, results: bool) -> TrackingTable:
    """Read a KITTI tracking label file (`results=False`) or a result file with a score column."""
    path = str(path)
    want = RESULT_FIELDS if results else LABEL_FIELDS
    text = read_text(path)
    raw_lines = text.splitlines()
    fields = [raw.split() for raw in raw_lines]
    lines = [number for number, f in enumerate(fields, start=1) if f]
    if len(lines) < len(fields):
        raw_lines = [raw_lines[n - 1] for n in lines]
        fields = [f for f in fields if f]
    types = [f[2] if len(f) > 2 else "" for f in fields]
    counts = {len(f) for f in fields}
    arr = None
    if len(counts) == 1 and counts <= {want}:  # uniform rows: parse all numbers in one call
        try:
            arr = np.loadtxt(raw_lines, dtype=float, comments=None, ndmin=2, usecols=[0, 1] + list(range(3, want)))
        except ValueError:
            arr = None  # parsed again row by row, which names the offending line
    if arr is None:
        arr = _parse_rows_checked(path, lines, fields, results, want)
    else:
        not_finite = ~np.isfinite(arr).all(axis=1)
        if np.any(not_finite):
            raise InputError("NaN or infinite value", path, lines[int(np.flatnonzero(not_finite)[0])])
        if want == LABEL_FIELDS:
            arr = np.concatenate([arr, np.full((len(arr), 1), math.nan)], axis=1)
    frame = _integers(arr[:, 0], 0, MAX_FRAMES, "frame", path, lines)
    track_id = _integers(arr[:, 1], -MAX_TRACK_ID, MAX_TRACK_ID, "track id", path, lines)
    return TrackingTable(
        path=path,
        line=np.array(lines, dtype=np.int64),
        frame=frame,
        track_id=track_id,
        obj_type=np.array(types, dtype=object),
        truncated=arr[:, 2],
        occluded=arr[:, 3],
        alpha=arr[:, 4],
        bbox2d=arr[:, 5:9],
        hwl=arr[:, 9:12],
        xyz=arr[:, 12:15],
        ry=arr[:, 15],
        score=arr[:, 16],
    )


def _integers(values: np.ndarray, low: int, high: int, name: str, path: str, lines: list[int]) -> np.ndarray:
    """A column that must hold integers in [low, high) -> int64 (else an InputError naming the first bad line)."""
    inside = (values >= low) & (values < high)
    whole = inside & (values == np.trunc(values))
    if not np.all(whole):
        bad = int(np.flatnonzero(~whole)[0])
        value = f"{values[bad]:.17g}"
        if not inside[bad]:
            raise InputError(
                f"{name} {value} is out of range (must be at least {low:,} and below {high:,})", path, lines[bad]
            )
        raise InputError(f"{name} must be an integer, found {value}", path, lines[bad])
    return values.astype(np.int64)


def _parse_rows_checked(path: str, lines: list[int], fields: list[list[str]], results: bool, want: int) -> np.ndarray:
    """Row-by-row parse with a precise error; label rows may carry a score (18 fields) or not."""
    numbers = []
    for number, f in zip(lines, fields):
        if len(f) != want and not (not results and len(f) == RESULT_FIELDS):
            kind = "result" if results else "label"
            raise InputError(f"expected {want} fields in a KITTI tracking {kind} row, found {len(f)}", path, number)
        try:
            values = list(map(float, f[:2])) + list(map(float, f[3:]))
        except ValueError:
            raise InputError("non-numeric field in a KITTI tracking row", path, number) from None
        if not all(math.isfinite(v) for v in values):
            raise InputError("NaN or infinite value", path, number)
        numbers.append(values if len(values) == RESULT_FIELDS - 1 else values + [math.nan])
    return np.array(numbers, dtype=float).reshape(-1, RESULT_FIELDS - 1)


def format_tracking_rows(frame, track_id, obj_type, alpha, bbox2d, hwl, xyz, ry, score) -> str:
    """KITTI tracking result rows (truncation and occlusion written as 0, as AB3DMOT does)."""
    numbers = np.column_stack([alpha, bbox2d, hwl, xyz, ry, score]).tolist()
    row = "%d %d %s 0 0 %f %f %f %f %f %f %f %f %f %f %f %f %f\n"
    return "".join(
        row % (f, i, t, *v)
        for f, i, t, v in zip(np.asarray(frame).tolist(), np.asarray(track_id).tolist(), obj_type, numbers)
    )


def format_label_rows(frame, track_id, obj_type, truncated, occluded, alpha, bbox2d, hwl, xyz, ry) -> str:
    """KITTI tracking ground-truth rows (17 fields) with integer truncation and occlusion levels."""
    ints = np.column_stack([frame, track_id]).astype(np.int64).tolist()
    levels = np.column_stack([truncated, occluded]).astype(np.int64).tolist()
    numbers = np.column_stack([alpha, bbox2d, hwl, xyz, ry]).tolist()
    row = "%d %d %s %d %d %f %f %f %f %f %f %f %f %f %f %f %f\n"
    return "".join(row % (f, i, t, tr, oc, *v) for (f, i), t, (tr, oc), v in zip(ints, obj_type, levels, numbers))


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Write a text file whole or not at all."""
    write_bytes_atomic(path, text.encode())


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> None:
    """Write a file whole or not at all (temporary file in the same folder, then rename), with the
    permissions `open()` would give it (0666 less the umask; mkstemp's own are 0600)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def _umask() -> int:
    """The process's umask, read without changing it (Linux /proc; else set and restore it)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except OSError:
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def missing_bbox2d(bbox2d: np.ndarray) -> np.ndarray:
    """Rows (N,) whose 2D box is missing: all four values -1 (what mot3d writes for a track
    without one) or all four 0 (a tracker that carries a missing box as zeros)."""
    bbox2d = np.asarray(bbox2d, dtype=float).reshape(-1, 4)
    return np.all(bbox2d == NO_BBOX2D, axis=1) | np.all(bbox2d == 0.0, axis=1)


# ----------------------------------------------------------------------------------------------
# AB3DMOT detection files


@dataclass
class DetectionTable:
    """AB3DMOT-style detections of one file: `frame,type,x1,y1,x2,y2,score,h,w,l,x,y,z,ry,alpha`."""

    path: str
    line: np.ndarray  # 1-based source line of each row
    frame: np.ndarray
    type_id: np.ndarray
    bbox2d: np.ndarray
    score: np.ndarray
    hwl: np.ndarray
    xyz: np.ndarray
    ry: np.ndarray
    alpha: np.ndarray

    def __len__(self) -> int:
        return len(self.frame)


def _detection_row_problem(fields: list[str]) -> str | None:
    if len(fields) != len(DETECTION_COLUMNS):
        return f"expected {len(DETECTION_COLUMNS)} comma-separated columns ({','.join(DETECTION_COLUMNS)}), found {len(fields)}"
    try:
        values = [float(v) for v in fields]
    except ValueError:
        return "non-numeric column"
    for name, v in zip(DETECTION_COLUMNS, values):
        if not math.isfinite(v):
            return f"column '{name}' is {v}"
    if values[0] < 0 or values[0] != int(values[0]):
        return "column 'frame' must be a non-negative integer"
    if int(values[1]) not in DETECTION_TYPES or values[1] != int(values[1]):
        return f"column 'type' must be one of {sorted(DETECTION_TYPES)} (1 Pedestrian, 2 Car, 3 Cyclist), found {fields[1]}"
    for name in ("h", "w", "l"):
        v = values[DETECTION_COLUMNS.index(name)]
        if v <= 0:
            return f"column '{name}' (box size) must be positive, found {v}"
    return None


def read_detections(path: str | os.PathLike) -> DetectionTable:
    """Read an AB3DMOT detection file. Validates every row; errors name file:line and column."""
    path = str(path)
    text = read_text(path)
    rows, lines = [], []
    for number, raw in enumerate(text.splitlines(), start=1):
        raw = raw.strip()
        if not raw:
            continue
        fields = raw.split(",")
        problem = _detection_row_problem(fields)
        if problem:
            raise InputError(problem, path, number)
        rows.append(raw)
        lines.append(number)
    arr = np.array([r.split(",") for r in rows], dtype=float).reshape(-1, len(DETECTION_COLUMNS))
    return DetectionTable(
        path=path,
        line=np.array(lines, dtype=np.int64),
        frame=arr[:, 0].astype(np.int64),
        type_id=arr[:, 1].astype(np.int64),
        bbox2d=arr[:, 2:6],
        score=arr[:, 6],
        hwl=arr[:, 7:10],
        xyz=arr[:, 10:13],
        ry=arr[:, 13],
        alpha=arr[:, 14],
    )


def format_detections(frame, type_id, bbox2d, score, hwl, xyz, ry, alpha) -> str:
    rows = []
    for i in range(len(frame)):
        values = [*bbox2d[i], score[i], *hwl[i], *xyz[i], ry[i], alpha[i]]
        rows.append("%d,%d," % (frame[i], type_id[i]) + ",".join("%.4f" % v for v in values) + "\n")
    return "".join(rows)


# ----------------------------------------------------------------------------------------------
# Calibration and poses

_CALIB_ALIASES = {"R_rect": "R0_rect", "Tr_velo_cam": "Tr_velo_to_cam", "Tr_imu_velo": "Tr_imu_to_velo"}
_CALIB_SHAPES = {
    "P0": (3, 4),
    "P1": (3, 4),
    "P2": (3, 4),
    "P3": (3, 4),
    "R0_rect": (3, 3),
    "Tr_velo_to_cam": (3, 4),
    "Tr_imu_to_velo": (3, 4),
}


def _homogeneous(m: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[: m.shape[0], : m.shape[1]] = m
    return out


@dataclass
class Calib:
    """A KITTI tracking calibration file. Matrices as 4x4 homogeneous transforms where rigid."""

    path: str
    P2: np.ndarray  # 3x4 projection of the left colour camera (rectified)
    R0_rect: np.ndarray  # 4x4
    Tr_velo_to_cam: np.ndarray  # 4x4
    Tr_imu_to_velo: np.ndarray  # 4x4
    matrices: dict = field(default_factory=dict)

    @property
    def cam_from_imu(self) -> np.ndarray:
        """Rectified camera <- IMU (AB3DMOT's `C`)."""
        return self.R0_rect @ self.Tr_velo_to_cam @ self.Tr_imu_to_velo

    @property
    def cam_from_velo(self) -> np.ndarray:
        return self.R0_rect @ self.Tr_velo_to_cam


def read_calib(path: str | os.PathLike) -> Calib:
    path = str(path)
    matrices: dict[str, np.ndarray] = {}
    text = read_text(path)
    for number, raw in enumerate(text.splitlines(), start=1):
        raw = raw.strip()
        if not raw:
            continue
        key, _, rest = raw.partition(":") if ":" in raw.split()[0] else raw.partition(" ")
        key = _CALIB_ALIASES.get(key.strip(), key.strip())
        try:
            values = np.array(rest.split(), dtype=float)
        except ValueError:
            raise InputError(f"non-numeric value in calibration entry '{key}'", path, number) from None
        shape = _CALIB_SHAPES.get(key)
        if shape is not None:
            if values.size != shape[0] * shape[1]:
                raise InputError(
                    f"calibration entry '{key}' needs {shape[0] * shape[1]} numbers, found {values.size}", path, number
                )
            values = values.reshape(shape)
        matrices[key] = values
    for key in ("P2", "R0_rect", "Tr_velo_to_cam", "Tr_imu_to_velo"):
        if key not in matrices:
            raise InputError(f"calibration entry '{key}' is missing", path)
    return Calib(
        path=path,
        P2=matrices["P2"],
        R0_rect=_homogeneous(matrices["R0_rect"]),
        Tr_velo_to_cam=_homogeneous(matrices["Tr_velo_to_cam"]),
        Tr_imu_to_velo=_homogeneous(matrices["Tr_imu_to_velo"]),
        matrices=matrices,
    )


def format_calib(P2: np.ndarray, R0_rect: np.ndarray, Tr_velo_to_cam: np.ndarray, Tr_imu_to_velo: np.ndarray) -> str:
    def row(name, m):
        return name + ": " + " ".join("%.12e" % v for v in np.asarray(m).reshape(-1)) + "\n"

    return "".join(
        [row(f"P{i}", P2) for i in range(4)]
        + [
            row("R0_rect", np.asarray(R0_rect)[:3, :3]),
            row("Tr_velo_to_cam", np.asarray(Tr_velo_to_cam)[:3, :4]),
            row("Tr_imu_to_velo", np.asarray(Tr_imu_to_velo)[:3, :4]),
        ]
    )


def read_poses(path: str | os.PathLike) -> np.ndarray:
    """A pose file (one 3x4 row-major [R|t] per line) -> (N, 4, 4). Each R must be a rotation
    (orthonormal with determinant +1, within ROTATION_TOLERANCE): an all-zero row, a scaled or
    mirrored matrix is an InputError naming the line, not a singular matrix deep in the tracker."""
    path = str(path)
    rows = []
    text = read_text(path)
    for number, raw in enumerate(text.splitlines(), start=1):
        fields = raw.split()
        if not fields:
            continue
        if len(fields) != 12:
            raise InputError(f"a pose row needs 12 numbers (3x4 row-major), found {len(fields)}", path, number)
        try:
            values = [float(v) for v in fields]
        except ValueError:
            raise InputError("non-numeric value in a pose row", path, number) from None
        if not all(math.isfinite(v) for v in values):
            raise InputError("NaN or infinite value in a pose row", path, number)
        problem = _rotation_problem(np.array(values).reshape(3, 4)[:, :3])
        if problem:
            raise InputError(f"the pose's rotation (columns 1-3, 5-7, 9-11) {problem}", path, number)
        rows.append(values)
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, :] = np.array(rows, dtype=float).reshape(-1, 3, 4)
    return poses


def _rotation_problem(r: np.ndarray) -> str | None:
    orthogonality = float(np.abs(r.T @ r - np.eye(3)).max())
    if orthogonality > ROTATION_TOLERANCE:
        return f"is not orthonormal (max |R^T R - I| = {orthogonality:.3g} > {ROTATION_TOLERANCE:g})"
    det = float(np.linalg.det(r))
    if abs(det - 1.0) > ROTATION_TOLERANCE:
        return f"is not a rotation (determinant {det:.6g}, must be 1)"
    return None


def format_poses(poses: np.ndarray) -> str:
    return "".join(" ".join("%.9f" % v for v in p[:3, :].reshape(-1)) + "\n" for p in np.asarray(poses))


def read_seqmap(path: str | os.PathLike) -> dict[str, int]:
    """`SSSS empty 000000 NNNNNN` lines -> {sequence: number of frames}."""
    path = str(path)
    seqs: dict[str, int] = {}
    for number, raw in enumerate(read_text(path).splitlines(), start=1):
        fields = raw.split()
        if not fields:
            continue
        if len(fields) != 4 or not fields[3].isdigit():
            raise InputError("expected 'SSSS empty 000000 NNNNNN'", path, number)
        if int(fields[3]) >= MAX_FRAMES:
            raise InputError(f"{int(fields[3])} frames: a sequence must have fewer than {MAX_FRAMES:,}", path, number)
        seqs[fields[0]] = int(fields[3])
    return seqs


# ----------------------------------------------------------------------------------------------
# Frames and poses


def _cam_to_ego_h() -> np.ndarray:
    a = np.eye(4)
    a[:3, :3] = CAM_TO_EGO
    return a


def camera_poses_to_ego(poses: np.ndarray) -> np.ndarray:
    """Camera poses cam_0 <- cam_k (N, 4, 4) -> ego poses ego_0 <- ego_k in the ego axes."""
    a = _cam_to_ego_h()
    return a @ np.asarray(poses, float) @ a.T


def ego_from_velo(calib: Calib) -> np.ndarray:
    """Ego (box) frame <- velodyne: the extrinsic that turns LiDAR poses T into ego poses
    `X T X^-1` and LiDAR points into the boxes' frame."""
    return _cam_to_ego_h() @ calib.cam_from_velo


def image_from_ego(calib: Calib) -> np.ndarray:
    """The 3x4 projection of ego-frame points to the left colour image's homogeneous pixels:
    `P2 @ ego_to_camera` (boxes are in the rectified camera's axes, so R0_rect is not involved)."""
    return calib.P2 @ _cam_to_ego_h().T


def _rigid_inverse_by_transpose(m: np.ndarray) -> np.ndarray:
    """[R | t]^-1 taken as [R^T | -R^T t], as AB3DMOT's calibration code does (exact only for an
    orthonormal R; KITTI's calibration rotations are orthonormal to about 1e-7)."""
    out = np.eye(4)
    out[:3, :3] = m[:3, :3].T
    out[:3, 3] = np.dot(-m[:3, :3].T, m[:3, 3])
    return out


def reference_body_from_ego(calib: Calib) -> np.ndarray:
    """IMU <- ego as AB3DMOT maps a track centre to the IMU frame for its ego compensation
    (`calib.rect_to_imu`: the inverse of R0_rect, then Tr_velo_to_cam and Tr_imu_to_velo inverted
    by transposing their rotations), composed with the camera-to-ego axis change. Not exactly the
    inverse of `reference_ego_from_body`: the original's two maps differ by about 1e-7."""
    rect_to_ref = np.eye(4)
    rect_to_ref[:3, :3] = np.linalg.inv(calib.R0_rect[:3, :3])
    rect_to_imu = (
        _rigid_inverse_by_transpose(calib.Tr_imu_to_velo) @ _rigid_inverse_by_transpose(calib.Tr_velo_to_cam)
    ) @ rect_to_ref
    return rect_to_imu @ _cam_to_ego_h().T


def reference_ego_from_body(calib: Calib) -> np.ndarray:
    """Ego <- IMU as AB3DMOT maps a track centre back (`calib.imu_to_rect`: C = R0_rect
    Tr_velo_to_cam Tr_imu_to_velo), composed with the camera-to-ego axis change."""
    return _cam_to_ego_h() @ calib.cam_from_imu


def frame_rows(frame: np.ndarray, n_frames: int) -> list[np.ndarray]:
    """Row indices of each frame 0..n_frames-1 (rows in file order within a frame)."""
    order = np.argsort(frame, kind="stable")
    bounds = np.searchsorted(frame[order], np.arange(n_frames + 1))
    return [order[bounds[f] : bounds[f + 1]] for f in range(n_frames)]


def format_tracks_text(frames) -> str:
    """KITTI tracking result rows of a stream's tracks, from `(frame, tracks)` pairs in frame order;
    `tracks` has the fields of a mot3d.tracks message (ids, classes, boxes in the ego frame,
    alpha, bbox2d, scores; `kitti_ry`, when given, is written as the heading instead of the
    boxes' yaw converted); a message without the optional bbox2d / alpha gets rows with -1 -1 -1 -1
    / -10 (`missing_bbox2d`). The one place tracks become result rows (`mot3d track` and `mot3d run`)."""
    parts = [(f, t) for f, t in frames if len(t.ids)]
    if not parts:
        return ""
    frame = np.concatenate([np.full(len(t.ids), f) for f, t in parts])
    ids = np.concatenate([t.ids for _, t in parts])
    classes = [c for _, t in parts for c in t.classes]
    alpha = np.concatenate([np.full(len(t.ids), NO_ALPHA) if t.alpha is None else t.alpha for _, t in parts])
    bbox2d = np.concatenate([np.full((len(t.ids), 4), NO_BBOX2D) if t.bbox2d is None else t.bbox2d for _, t in parts])
    hwl, xyz, ry = ego_to_kitti_boxes(np.concatenate([t.boxes for _, t in parts]))
    if any(getattr(t, "kitti_ry", None) is not None for _, t in parts):
        ry = np.concatenate(
            [t.kitti_ry if t.kitti_ry is not None else ego_to_kitti_boxes(t.boxes)[2] for _, t in parts]
        )
    return format_tracking_rows(
        frame, ids, classes, alpha, bbox2d, hwl, xyz, ry, np.concatenate([t.scores for _, t in parts])
    )
