"""Whether a run of the pipeline is complete, and if not exactly what is missing.

A run is complete when every frame of every announced stream was tracked (one tracks message
per frame; a frame a restarted tracker published again must be identical) and evaluated (the
final metrics cover every frame, none of them without tracks), no node failed or was left
unrecovered, no message went missing (sequence gaps), nothing timed out or stalled, the run was
not interrupted, and every output (recording, logs, result files) could be written. `judge`
checks all of it from what the collector saw on the hub and what the launcher did; each problem
names its kind (PROBLEM_KINDS) and the streams, frames, nodes or files concerned. `mot3d run`
writes the verdict into OUT/run.json and OUT/metrics.json and exits with INCOMPLETE_EXIT_CODE
when it is not complete.
"""

from __future__ import annotations

import errno
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from pipeline import codecs

INCOMPLETE_EXIT_CODE = 3

PROBLEM_KINDS = (
    "interrupted",  # SIGINT / SIGTERM
    "stalled",  # no node made progress for the launcher's stall timeout
    "node_failed",  # a node failed more often than it may be restarted
    "stream_not_announced",  # a stream asked for whose start never arrived
    "frames_not_tracked",  # frames without a tracks message
    "frames_tracked_twice",  # a frame with two different tracks messages
    "no_final_metrics",
    "frames_not_evaluated",  # frames outside the final metrics
    "frames_without_tracks",  # evaluated, but the tracks never arrived
    "timeout",  # a node gave up waiting
    "gaps",  # messages a node's sequence numbers say it missed
    "frames_missed",  # frames a (restarted) node never received
    "disk_full",  # a write failed for want of space
    "write_error",  # another write failure
)


@dataclass
class Problem:
    kind: str
    detail: str

    def __post_init__(self):
        assert self.kind in PROBLEM_KINDS, self.kind

    def __str__(self) -> str:
        return f"{self.kind}: {self.detail}"


@dataclass
class Verdict:
    complete: bool
    problems: list[Problem] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  # what happened and was recovered (restarts, rejections)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> Verdict:
        return cls(d["complete"], [Problem(**p) for p in d["problems"]], list(d.get("notes", [])))

    def kinds(self) -> set[str]:
        return {p.kind for p in self.problems}

    def summary(self) -> str:
        if self.complete:
            return "complete"
        return "INCOMPLETE: " + "; ".join(map(str, self.problems))


def frame_ranges(frames) -> str:
    """'0-37, 40, 42-44' of a sorted iterable of ints."""
    frames = sorted(frames)
    out, start = [], None
    for i, f in enumerate(frames):
        if start is None:
            start = f
        if i + 1 == len(frames) or frames[i + 1] != f + 1:
            out.append(str(start) if start == f else f"{start}-{f}")
            start = None
    return ", ".join(out)


def _same_tracks(a: codecs.Tracks, b: codecs.Tracks) -> bool:
    """Equal but for the sequence number (what a restarted tracker publishes again)."""
    from pipeline import codecs

    oa, ob = codecs.to_obj(a), codecs.to_obj(b)
    oa["header"].pop("seq")
    ob["header"].pop("seq")
    return oa == ob


def judge(
    seqs: list[str],
    announced: dict[str, int],
    tracks: list[codecs.Tracks],
    final: codecs.Metrics | None,
    health: dict[str, list[codecs.Health]],
    launcher,
    evaluated: bool = True,
    write_errors: list[tuple[str, OSError]] = (),
) -> Verdict:
    """The verdict of a run of `seqs`. `announced`: stream -> frame count (mot3d.stream_start);
    `tracks`: every tracks message the collector received; `final`: the final metrics (None if
    none arrived); `health`: per node, the last health message of each of its processes;
    `launcher`: the pipeline.launcher.Launcher after its run; `write_errors`: (path, error) of the
    outputs that could not be written."""
    problems: list[Problem] = []
    notes: list[str] = []
    if launcher.interrupted:
        problems.append(Problem("interrupted", f"by {launcher.interrupted}: the nodes were stopped before the end"))
    if launcher.stalled:
        problems.append(Problem("stalled", launcher.stalled))
    if launcher.failed:
        child = launcher.children[launcher.failed]
        problems.append(
            Problem(
                "node_failed",
                f"{launcher.failed} exited with code {child.exit_code} (restarted {child.restarts} time(s), "
                f"{child.spec.max_restarts} allowed)",
            )
        )
    for seq in seqs:
        if seq not in announced:
            problems.append(Problem("stream_not_announced", f"stream {seq}: its start never arrived"))
    problems += _tracking_problems(seqs, announced, tracks, notes)
    if evaluated:
        problems += _evaluation_problems(seqs, announced, final)
    problems += _health_problems(health, notes)
    for path, error in [*write_errors, *launcher.log_errors]:
        kind = "disk_full" if error.errno == errno.ENOSPC else "write_error"
        problems.append(Problem(kind, f"cannot write {path}: {error.strerror or error}"))
    for name, child in launcher.children.items():
        if child.restarts and not launcher.failed:
            notes.append(f"{name} restarted {child.restarts} time(s)")
    return Verdict(not problems, problems, notes)


def _tracking_problems(seqs, announced, tracks, notes) -> list[Problem]:
    problems = []
    by_frame: dict[tuple[str, int], codecs.Tracks] = {}
    twice: dict[str, list[int]] = {}
    republished = 0
    for t in tracks:
        key = (t.header.stream, t.header.frame)
        first = by_frame.setdefault(key, t)
        if first is not t:
            if _same_tracks(first, t):
                republished += 1
            else:
                twice.setdefault(t.header.stream, []).append(t.header.frame)
    if republished:
        notes.append(f"{republished} frame(s) tracked again (identically) after a tracker restart")
    for seq in seqs:
        n = announced.get(seq)
        if n is None:
            continue
        missing = [f for f in range(n) if (seq, f) not in by_frame]
        if missing:
            problems.append(
                Problem("frames_not_tracked", f"stream {seq}: {len(missing)} of {n} frames ({frame_ranges(missing)})")
            )
        if seq in twice:
            problems.append(
                Problem(
                    "frames_tracked_twice",
                    f"stream {seq}: frames {frame_ranges(set(twice[seq]))} have two different tracks messages",
                )
            )
    return problems


def _evaluation_problems(seqs, announced, final) -> list[Problem]:
    if final is None:
        return [Problem("no_final_metrics", "the evaluator published no final metrics")]
    problems = []
    for seq in seqs:
        n = announced.get(seq)
        evaluated = final.frames_evaluated.get(seq, 0)
        if n is not None and evaluated != n:
            problems.append(Problem("frames_not_evaluated", f"stream {seq}: {evaluated} of {n} frames evaluated"))
        without = final.frames_without_tracks.get(seq, 0)
        if without:
            problems.append(
                Problem("frames_without_tracks", f"stream {seq}: {without} frames evaluated without tracks")
            )
    return problems


def _health_problems(health: dict[str, list[codecs.Health]], notes: list[str]) -> list[Problem]:
    problems = []
    for node, processes in sorted(health.items()):
        for h in processes:
            extra = h.extra
            gaps = sum(h.gaps.values())
            if gaps:
                where = ", ".join(f"{k}: {n}" for k, n in sorted(h.gaps.items()))
                problems.append(Problem("gaps", f"{node} (pid {h.pid}) missed {gaps} message(s) ({where})"))
            if extra.get("frames_missed"):
                problems.append(
                    Problem(
                        "frames_missed", f"{node} (pid {h.pid}) never received {int(extra['frames_missed'])} frame(s)"
                    )
                )
            if extra.get("end_timeouts"):
                problems.append(
                    Problem(
                        "timeout",
                        f"{node} (pid {h.pid}) gave up waiting {int(extra['end_timeouts'])} time(s) at the end of a "
                        "stream (see its log)",
                    )
                )
            if extra.get("frames_without_groundtruth"):
                problems.append(
                    Problem(
                        "frames_not_evaluated",
                        f"{node} (pid {h.pid}): {int(extra['frames_without_groundtruth'])} frame(s) without ground truth",
                    )
                )
            if extra.get("disk_full"):
                problems.append(Problem("disk_full", f"{node} (pid {h.pid}): no space left on the device it writes to"))
            if extra.get("write_errors"):
                problems.append(Problem("write_error", f"{node} (pid {h.pid}): a write failed (see its log)"))
            if h.rejected:
                rejected = ", ".join(f"{reason} {n}" for reason, n in sorted(h.rejected.items()))
                notes.append(f"{node} (pid {h.pid}) rejected: {rejected}")
            if extra.get("streams_restored"):
                notes.append(f"{node} (pid {h.pid}) resumed {int(extra['streams_restored'])} stream(s) from snapshots")
            if extra.get("recovered_messages"):
                notes.append(f"{node} (pid {h.pid}) caught up on {int(extra['recovered_messages'])} cached message(s)")
    return problems
