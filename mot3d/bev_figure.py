"""Bird's-eye-view pictures of one sequence's tracking with the evaluator's verdicts (`mot3d viz`).

What is drawn comes from `IncrementalEvaluator.verdicts` — the pass behind the reported CLEAR MOT
numbers, the same matching as `mot3d eval` — joined with the boxes by (frame, id):

- ground truth: grey outline (matched), red dashed outline and "miss" (a false negative), faint
  dotted (ignored: truncated, occluded or a neighbouring type);
- tracks: filled in their id's colour with the id (the colour the live Foxglove view uses), with a
  trail of their last centres; a false positive gets a red cross and "FP"; tracks below the score
  threshold of that pass, or ignored, are faint;
- an ID switch is a magenta star with "IDSW a->b", a fragmentation an orange diamond with "FRAG";
- the LiDAR scan in grey when DIR/velodyne/SSSS/NNNNNN.bin exists.

The view is the ego frame from above, x (forward) up and y (left) to the left; trails are moved
into the current frame with DIR/poses_orbslam3/ when it exists. `draw_frame` returns the counts of
what it drew, which the command reports. `FrameRenderer` draws the figure's static parts once and
each frame over a copy of them (blitting): the static parts were 6 of every 7 ms drawn.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.foxglove_scene import id_color
from pipeline.geometry import box_corners_bev
from pipeline.scene_style import TRAIL_FRAMES  # the live view's trail: the same as the pictures'

MAX_POINTS = 40_000  # LiDAR points drawn per frame (a random subset beyond)
VERDICT_KEYS = ("false_positives", "missed", "id_switches", "fragmentations")


@dataclass
class SequenceView:
    """One sequence and class, ready to draw frame by frame."""

    seq: str
    category: str
    threshold: float | None
    verdicts: object  # nodes.evaluator.engine.Verdicts of this sequence
    gt_boxes: dict  # (frame, id) -> box (ego frame)
    res_boxes: dict  # (frame, track id) -> box
    poses: np.ndarray | None  # (n, 4, 4) world <- ego, for the trails
    scans: object  # frame -> (N, 3) points in the ego frame, or None
    limits: tuple  # (y_min, y_max, x_min, x_max) of the view, metres

    def frame_rows(self, frame: int):
        v = self.verdicts
        return np.flatnonzero(v.gt_frame == frame), np.flatnonzero(v.res_frame == frame)


def view_limits(boxes: list[np.ndarray], margin: float = 5.0) -> tuple:
    """A square view holding every box centre (and the ego), with a margin."""
    centres = np.concatenate([b[:, :2] for b in boxes if len(b)] + [np.zeros((1, 2))])
    x0, x1 = centres[:, 0].min() - margin, centres[:, 0].max() + margin
    y0, y1 = centres[:, 1].min() - margin, centres[:, 1].max() + margin
    side = max(x1 - x0, y1 - y0)
    xc, yc = (x0 + x1) / 2, (y0 + y1) / 2
    return yc - side / 2, yc + side / 2, xc - side / 2, xc + side / 2


def _plot_xy(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ego (x forward, y left) -> plot (right, up) = (-y, x)."""
    return -xy[..., 1], xy[..., 0]


def _outline(ax, box, **style):
    from matplotlib.patches import Polygon

    corners = box_corners_bev(box[None])[0]
    u, v = _plot_xy(corners)
    return ax.add_patch(Polygon(np.c_[u, v], closed=True, **style))


def _trail(view: SequenceView, track_id: int, frame: int) -> np.ndarray:
    """The track's centres over the last frames, in the ego frame of `frame`."""
    points = []
    for f in range(max(0, frame - TRAIL_FRAMES + 1), frame + 1):
        box = view.res_boxes.get((f, track_id))
        if box is None:
            continue
        centre = np.r_[box[:3], 1.0]
        if view.poses is not None and f != frame:
            centre = np.linalg.solve(view.poses[frame], view.poses[f] @ centre)
        points.append(centre[:2])
    return np.array(points).reshape(-1, 2)


def setup_axes(ax, view: SequenceView) -> None:
    """The parts every frame shares: limits, grid, labels, the ego."""
    y0, y1, x0, x1 = view.limits
    ax.set_xlim(-y1, -y0)
    ax.set_ylim(x0, x1)
    ax.set_aspect("equal")
    ax.grid(True, color="#e6e6e6", lw=0.5)
    ax.set_xlabel("-y (m, right)")
    ax.set_ylabel("x (m, forward)")
    ax.plot([0], [0], marker=(3, 0, 0), ms=10, color="black", zorder=5)  # the ego, facing up


def draw_frame(ax, view: SequenceView, frame: int) -> dict:
    """Draw one frame on `ax` (set up by `setup_axes`; the previous frame's artists are removed);
    returns the verdicts drawn, by kind."""
    for artist in getattr(ax, "_mot3d_frame_artists", []):
        artist.remove()
    before = set(ax.get_children())
    drawn = _draw(ax, view, frame)
    ax._mot3d_frame_artists = [a for a in ax.get_children() if a not in before]
    return drawn


def _draw(ax, view: SequenceView, frame: int) -> dict:
    v = view.verdicts
    gt_rows, res_rows = view.frame_rows(frame)
    scan = view.scans(frame) if view.scans is not None else None
    if scan is not None:
        u, w = _plot_xy(scan[:, :2])
        ax.scatter(u, w, s=0.15, c="#9a9a9a", linewidths=0, rasterized=True, zorder=0)

    drawn = dict.fromkeys(VERDICT_KEYS, 0)
    for i in gt_rows.tolist():
        box = view.gt_boxes[(frame, int(v.gt_id[i]))]
        if v.gt_ignored[i]:
            _outline(ax, box, fill=False, ec="#b0b0b0", lw=0.8, ls=":", zorder=2)
        elif v.missed[i]:
            _outline(ax, box, fill=False, ec="red", lw=1.6, ls="--", zorder=3)
            u, w = _plot_xy(box[:2])
            ax.annotate("miss", (u, w), xytext=(4, -10), textcoords="offset points", color="red", fontsize=7)
            drawn["missed"] += 1
        else:
            _outline(ax, box, fill=False, ec="#404040", lw=1.0, zorder=3)
        u, w = _plot_xy(box[:2])
        if v.id_switch[i]:
            ax.plot(u, w, marker="*", ms=14, color="magenta", zorder=7)
            previous = _previous_track(v, i)
            ax.annotate(
                f"IDSW {previous}->{int(v.gt_track[i])}",
                (u, w),
                xytext=(6, 6),
                textcoords="offset points",
                color="magenta",
                fontsize=8,
                weight="bold",
            )
            drawn["id_switches"] += 1
        if v.fragmentation[i]:
            ax.plot(u, w, marker="D", ms=8, mfc="none", mec="darkorange", mew=1.8, zorder=7)
            ax.annotate("FRAG", (u, w), xytext=(6, -12), textcoords="offset points", color="darkorange", fontsize=7)
            drawn["fragmentations"] += 1

    for j in res_rows.tolist():
        track_id = int(v.res_id[j])
        box = view.res_boxes[(frame, track_id)]
        colour = id_color(track_id)
        faint = not v.res_kept[j] or v.res_ignored[j]
        trail = _trail(view, track_id, frame)
        if len(trail) >= 2:
            tu, tw = _plot_xy(trail)
            ax.plot(tu, tw, color=colour, lw=1.2, alpha=0.35 if faint else 0.9, zorder=4)
        _outline(ax, box, fc=(*colour, 0.12 if faint else 0.45), ec=colour, lw=1.2, zorder=4)
        u, w = _plot_xy(box[:2])
        ax.annotate(str(track_id), (u, w), xytext=(-4, 5), textcoords="offset points", fontsize=7, color="black")
        if v.false_positive[j]:
            ax.plot(u, w, marker="x", ms=9, mew=2.0, color="red", zorder=6)
            ax.annotate("FP", (u, w), xytext=(5, -4), textcoords="offset points", color="red", fontsize=7)
            drawn["false_positives"] += 1
    threshold = "all tracks" if view.threshold is None else f"score >= {view.threshold:.2f}"
    ax.set_title(
        f"{view.seq} frame {frame}: {view.category} ({threshold})\n"
        f"FP {drawn['false_positives']}  miss {drawn['missed']}  IDSW {drawn['id_switches']}  "
        f"FRAG {drawn['fragmentations']}",
        fontsize=9,
    )
    return drawn


def _previous_track(v, i: int) -> int:
    """The track the ground-truth object had before the switch at row i (its last earlier match)."""
    same = np.flatnonzero((v.gt_seq == v.gt_seq[i]) & (v.gt_id == v.gt_id[i]) & (v.gt_frame < v.gt_frame[i]))
    matched = same[v.gt_track[same] >= 0]
    return int(v.gt_track[matched[np.argmax(v.gt_frame[matched])]]) if len(matched) else -1


def legend(fig) -> None:
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = [
        Patch(fc="none", ec="#404040", label="ground truth"),
        Patch(fc="none", ec="red", ls="--", label="missed object"),
        Patch(fc=(*id_color(3), 0.45), ec=id_color(3), label="track (id colour)"),
        Line2D([], [], marker="x", color="red", ls="none", mew=2, label="false positive"),
        Line2D([], [], marker="*", color="magenta", ls="none", ms=10, label="ID switch"),
        Line2D([], [], marker="D", mfc="none", mec="darkorange", ls="none", label="fragmentation"),
    ]
    fig.legend(handles=handles, loc="lower center", ncol=3, fontsize=7, frameon=False)


class FrameRenderer:
    """Frames as RGB images: the axes, ticks, grid and legend are drawn once; each frame restores
    them and draws only its own artists (blitting)."""

    FIGSIZE = (6.4, 7.0)

    def __init__(self, view: SequenceView, dpi: int):
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        self.view = view
        self.fig, self.ax = plt.subplots(figsize=self.FIGSIZE, dpi=dpi)
        self.fig.subplots_adjust(left=0.12, right=0.97, top=0.92, bottom=0.14)
        legend(self.fig)
        setup_axes(self.ax, view)
        self.fig.canvas.draw()
        self._background = self.fig.canvas.copy_from_bbox(self.fig.bbox)

    def render(self, frame: int):
        """(PIL RGB image, verdicts drawn by kind) of one frame."""
        from PIL import Image

        canvas = self.fig.canvas
        canvas.restore_region(self._background)
        drawn = draw_frame(self.ax, self.view, frame)
        for artist in sorted([*self.ax._mot3d_frame_artists, self.ax.title], key=lambda a: a.get_zorder()):
            self.ax.draw_artist(artist)
        pixels = np.asarray(canvas.buffer_rgba())
        return Image.fromarray(np.ascontiguousarray(pixels[..., :3])), drawn

    def close(self) -> None:
        import matplotlib.pyplot as plt

        plt.close(self.fig)
