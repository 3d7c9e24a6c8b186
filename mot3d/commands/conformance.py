"""`mot3d conformance --detector S`: check an external detector against the contract of schemas/.

Runs the tracker (following S) and, with --data, the replay's ground truth and the evaluator, on a
hub in this process; the detector is started by --command (with {endpoint} replaced by the hub's
endpoint) or by the user against --endpoint. Every message of S is recorded on the hub and checked
by mot3d/conformance.py; with the KITTI detections of the same source in DIR/detections/S_<Category>/,
the tracks are compared with offline tracking (`mot3d track`). Nothing waits for ever: the run
stops when the detector never comes up (--wait-timeout), when it left and the tracker did not end
within --end-grace seconds (an end of stream on the wrong key), or after --timeout.
"""

from __future__ import annotations

import threading
import time


def add_parser(sub) -> None:
    p = sub.add_parser(
        "conformance",
        help="check an external detector against the protocol of schemas/ (one PASS/FAIL line per rule)",
        description="Run the tracker (and, with --data, the replay's ground truth and the evaluator) against the "
        "detector S, check every message it publishes against the contract of schemas/README.md and, when "
        "DIR/detections/S_<Category>/ exist, compare the tracks with offline tracking. Writes OUT/data_0/, "
        "OUT/metrics.json, OUT/run.json, OUT/logs/ and OUT/conformance.json. Exit code 0 when every rule passed.",
    )
    p.add_argument("--detector", required=True, metavar="S", help="the detector's name (its keys and token)")
    p.add_argument("--data", default=None, help="KITTI-layout folder: ground truth, evaluation and offline comparison")
    p.add_argument("--seqs", default=None, help="comma-separated sequences of --data (default: all in label_02/)")
    p.add_argument(
        "--command",
        default=None,
        metavar="CMD",
        help='start the detector with this command line ({endpoint} is replaced), e.g. "python '
        'examples/python_detector.py --data DIR --endpoint {endpoint} --wait-for tracker,evaluator"',
    )
    p.add_argument(
        "--categories", default="Car,Pedestrian,Cyclist", help="comma-separated (default: Car,Pedestrian,Cyclist)"
    )
    p.add_argument(
        "--endpoint",
        default=None,
        help="hub endpoint (default: a free port with --command, else tcp/127.0.0.1:7447 for a detector you start)",
    )
    p.add_argument("--out", default=None, help="output folder (default: a new temporary folder)")
    p.add_argument("--wait-timeout", type=float, default=60.0, help="seconds to wait for mot/@alive/S (default: 60)")
    p.add_argument(
        "--end-grace",
        type=float,
        default=10.0,
        help="seconds the tracker may take to end after the detector left (default: 10)",
    )
    p.add_argument("--timeout", type=float, default=600.0, help="seconds the whole check may take (default: 600)")
    p.add_argument("--quiet", action="store_true", help="do not echo the node logs (they are still in OUT/logs/)")
    p.set_defaults(func=run)


def run(args) -> int:
    import json
    import tempfile
    from pathlib import Path

    from mot3d import conformance
    from mot3d.dataset_run import TRACKER, run_launch, write_outputs
    from pipeline.formats.dataset import KittiLayout, parse_categories

    categories = parse_categories(args.categories)
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="mot3d-conformance-"))
    out.mkdir(parents=True, exist_ok=True)
    layout = KittiLayout(args.data) if args.data else None
    seqs = layout.resolve_sequences(args.seqs) if layout else None
    endpoint = args.endpoint or ("auto" if args.command else "tcp/127.0.0.1:7447")
    config = _launch_config(args, seqs, categories, endpoint, out)
    watch = Watch(args)
    result = run_launch(config, echo=not args.quiet, on_start=watch.start, record_all=True)
    watch.finish()
    write_outputs(result, out, seqs)
    messages = [(key, payload) for _, key, payload in result.collector.received["all"]]
    tracker_health = result.collector.final_health().get(TRACKER)
    observed = conformance.Observed(
        detector=args.detector,
        messages=messages,
        categories=categories,
        alive=watch.alive_seen,
        evaluated=layout is not None,
        groundtruth_frames=_groundtruth_frames(messages) if layout else None,
        tracker_finished=result.launcher.children[TRACKER].exit_code == 0,
        tracker_health=tracker_health[-1] if tracker_health else None,
        tracks=_compare_tracks(layout, seqs, args.detector, categories, result) if layout else None,
    )
    results = conformance.check(observed)
    for note in watch.notes:
        print(f"mot3d conformance: {note}")
    for r in results:
        print(r.line())
    failed = [r.rule for r in results if r.passed is False]
    (out / "conformance.json").write_text(
        json.dumps(
            {"detector": args.detector, "results": [r.__dict__ for r in results], "notes": watch.notes}, indent=2
        )
        + "\n"
    )
    verdict = "every rule passed" if not failed else f"FAILED: {', '.join(failed)}"
    print(f"mot3d conformance: {args.detector}: {verdict} ({sum(r.passed is True for r in results)} passed) -> {out}")
    return 1 if failed else 0


def _launch_config(args, seqs, categories, endpoint, out):
    from mot3d.dataset_run import TRACKER, RunOptions, launch_config
    from pipeline.launcher import LaunchConfig, NodeSpec

    if seqs is None:  # the tracker alone
        tracker_args = {"detector": args.detector, "eos_from": args.detector, "categories": ",".join(categories)}
        return LaunchConfig([NodeSpec(TRACKER, "tracker", tracker_args, 0)], endpoint, str(out / "logs"))
    options = RunOptions.for_dataset(
        args.data,
        seqs,
        categories=categories,
        endpoint=endpoint,
        max_restarts=0,
        log_dir=str(out / "logs"),
        external_detector=args.detector,
        wait_timeout=args.wait_timeout,
    )
    return launch_config(options)


class Watch:
    """Runs beside the launcher: starts the detector command, follows the detector's liveliness
    token on the hub, and stops the launch when waiting any longer cannot help."""

    def __init__(self, args):
        self.args = args
        self.alive_seen = False
        self.gone_at: float | None = None
        self.notes: list[str] = []
        self.process = None
        self._done = threading.Event()

    def start(self, launcher, collector) -> None:
        import zenoh

        self.launcher = launcher
        key = f"mot/@alive/{self.args.detector}"
        self._token = launcher.hub.liveliness().declare_subscriber(key, zenoh.handlers.Callback(self._on_token))
        if self.args.command:
            self._start_command(launcher.endpoint)
        threading.Thread(target=self._watch, daemon=True).start()

    def _on_token(self, sample) -> None:
        import zenoh

        if sample.kind == zenoh.SampleKind.PUT:
            self.alive_seen, self.gone_at = True, None
        else:
            self.gone_at = time.monotonic()

    def _start_command(self, endpoint: str) -> None:
        import shlex
        import subprocess

        command = shlex.split(self.args.command.replace("{endpoint}", endpoint))
        self.process = subprocess.Popen(
            command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True
        )
        name = self.args.detector

        def pump() -> None:
            for line in self.process.stdout:
                self.launcher.emit(name, line.rstrip("\n"))

        threading.Thread(target=pump, daemon=True).start()

    def _watch(self) -> None:
        started = time.monotonic()
        while not self._done.wait(0.1):
            now = time.monotonic()
            if now - started > self.args.timeout:
                self._stop(f"stopped after --timeout {self.args.timeout:.0f} s")
            elif not self.alive_seen and now - started > self.args.wait_timeout:
                self._stop(
                    f"the detector did not declare mot/@alive/{self.args.detector} within {self.args.wait_timeout:.0f} s"
                )
            elif self.gone_at is not None and now - self.gone_at > self.args.end_grace:
                self._stop(
                    f"the detector left, and the tracker had not ended {self.args.end_grace:.0f} s later "
                    f"(it ends on mot/<stream>/eos/{self.args.detector})"
                )
            else:
                continue
            return

    def _stop(self, note: str) -> None:
        self.notes.append(note)
        self.launcher.shutdown()

    def finish(self) -> None:
        """After the launch: stop the watch and the detector command (if it still runs)."""
        import os
        import signal
        import subprocess

        self._done.set()
        if self.process is None:
            return
        try:
            code = self.process.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            os.killpg(self.process.pid, signal.SIGTERM)
            try:
                code = self.process.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                os.killpg(self.process.pid, signal.SIGKILL)
                code = self.process.wait()
            self.notes.append(f"the detector command was still running after the launch: stopped (exit code {code})")
            return
        if code != 0:
            self.notes.append(f"the detector command exited with code {code}")


def _groundtruth_frames(messages: list[tuple[str, bytes]]) -> dict[str, int]:
    """Frames per stream from the ground truth producer's (detector_replay's) ends of stream."""
    from mot3d.dataset_run import REPLAY
    from pipeline import codecs

    frames = {}
    for key, payload in messages:
        parts = key.split("/")
        if len(parts) == 4 and parts[2] == "eos" and parts[3] == REPLAY:
            end = codecs.decode(codecs.EndOfStream, payload)
            frames[end.header.stream] = end.frames
    return frames


def _compare_tracks(layout, seqs, detector, categories, result):
    """The `tracks` rule: the streamed tracks of each sequence equal offline tracking of the
    detector's own KITTI files, when DIR/detections/<detector>_<Category>/ hold them."""
    from collections import defaultdict

    from mot3d.conformance import RuleResult
    from mot3d.dataset_run import tracks_text
    from nodes.tracker.offline import load_sequence, results_text, track_sequence

    missing = [
        layout.detection_path(detector, c, s)
        for s in seqs
        for c in categories
        if not layout.detection_path(detector, c, s).is_file()
    ]
    if missing:
        return RuleResult("tracks", None, f"no offline detections of {detector} to compare with ({missing[0]})")
    streamed = defaultdict(dict)
    for t in result.collector.tracks():
        streamed[t.header.stream][t.header.frame] = t
    counts = layout.frame_counts()
    rows = 0
    for seq in seqs:
        inp = load_sequence(layout, seq, detector, categories, "none", counts.get(seq) or layout.count_frames(seq))
        offline = results_text(track_sequence(inp, categories, "default")[0])
        online = tracks_text(streamed.get(seq, {}))
        if online != offline:
            a, b = online.splitlines(), offline.splitlines()
            line = next((i for i, (x, y) in enumerate(zip(a, b)) if x != y), min(len(a), len(b)))
            return RuleResult(
                "tracks",
                False,
                f"{seq}: the tracks differ from `mot3d track --detector {detector}` from row {line + 1} "
                f"({len(a)} rows streamed, {len(b)} offline)",
            )
        rows += len(offline.splitlines())
    return RuleResult(
        "tracks", True, f"identical to `mot3d track --detector {detector}`: {rows} rows over {len(seqs)} sequence(s)"
    )
