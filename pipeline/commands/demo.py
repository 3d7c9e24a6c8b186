"""`mot3d demo`: the project's main job on its embedded default data — the synthetic scenario."""
from __future__ import annotations

import json
from pathlib import Path

SYNTH_STAMP = ".mot3d-synth.json"


def add_parser(sub) -> None:
    p = sub.add_parser("demo", help="synthesise the embedded scenario (cached), track it and evaluate it",
                       description="Runs `mot3d synth`, `mot3d track` and `mot3d eval` on the synthetic scenario; "
                                   "no downloads. The scenario is cached in OUT/data and regenerated when its settings change.")
    p.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    p.add_argument("--seed", type=int, default=0, help="scenario seed (default: 0)")
    p.add_argument("--frames", type=int, default=None, help="frames of the scenario (default: the synth default)")
    p.set_defaults(func=run)


def _synthesise_if_needed(data: Path, seed: int, frames: int | None) -> None:
    from pipeline.cli import main

    wanted = {"seed": seed, "frames": frames}
    stamp = data / SYNTH_STAMP
    if stamp.is_file() and json.loads(stamp.read_text()) == wanted:
        print(f"[demo] synthetic scenario cached in {data}")
        return
    print(f"[demo] mot3d synth --out {data}")
    argv = ["synth", "--out", str(data), "--seed", str(seed)] + (["--frames", str(frames)] if frames else [])
    if main(argv) != 0:
        raise SystemExit("mot3d demo: synth failed")
    stamp.write_text(json.dumps(wanted))


def run(args) -> int:
    from pipeline.cli import main

    out = Path(args.out)
    data, tracks, metrics = out / "data", out / "tracks", out / "metrics.json"
    _synthesise_if_needed(data, args.seed, args.frames)
    steps = [
        ["track", "--data", str(data), "--ego", "orbslam3", "--out", str(tracks)],
        ["eval", "--data", str(data), "--results", str(tracks / "data_0"), "--json", str(metrics)],
    ]
    for argv in steps:
        print(f"[demo] mot3d {' '.join(argv)}")
        code = main(argv)
        if code != 0:
            return code
    print(f"[demo] tracks in {tracks / 'data_0'}, metrics in {metrics}")
    print("[demo] next: the same on KITTI tracking data laid out like ../shared/kitti:\n"
          "         mot3d track --data DIR --ego orbslam3 --out OUT && mot3d eval --data DIR --results OUT/data_0")
    return 0
