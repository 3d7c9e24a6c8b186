"""Write schemas/examples/ from a real run: the payloads exactly as they went over the bus.

    python scripts/golden_examples.py --data ../shared/kitti [--out schemas/examples]

runs `mot3d run --seqs 0003,0007 --ego orbslam3` (recording every message), then copies chosen
messages of the recording byte for byte into <name>.msgpack and writes their JSON rendering
(msgpack bin as base64) into <name>.json. The choice: frame 87 of 0003 (two Car detections, the
worked example of schemas/README.md) for detections, ground truth, pose and tracks; frame 256 of 0007 (no
detection at all) for detections_empty; the replay's announcement and end of 0003; the tracker's source
announcement of 0003; the evaluator's final metrics; the tracker's last health message.
`point_cloud` is not taken from the run (the shared KITTI data has no LiDAR scans, and a real
scan is 100,000+ points): that example stays the hand-made three-point cloud.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from pipeline import codecs
from pipeline.mcap_io import Recording

REPO = Path(__file__).resolve().parents[1]
SEQS = "0003,0007"
FRAME = ("0003", 87)
EMPTY_FRAME = ("0007", 256)


def choices(key: str, header: dict, obj: dict) -> list[str]:
    """The example names this recorded message is (usually none)."""
    at = (header["stream"], header["frame"])
    names = []
    if at == FRAME:
        names += {
            "mot/0003/detections/pointrcnn": ["detections"],
            "mot/0003/groundtruth": ["groundtruth"],
            "mot/0003/pose/orbslam3": ["ego_pose"],
            "mot/0003/tracks": ["tracks"],
        }.get(key, [])
    if at == EMPTY_FRAME and key == "mot/0007/detections/pointrcnn":
        names.append("detections_empty")
    if key in ("mot/0003/eos/detector_replay", "mot/0003/source/tracker", "mot/0003/start/detector_replay"):
        kinds = {"mot3d.end_of_stream": "end_of_stream", "mot3d.source_switch": "source_switch"}
        names.append(kinds.get(header["schema"], "stream_start"))
    if key == "mot/@metrics/evaluator" and obj["final"]:
        names.append("metrics")
    if key == "mot/@health/tracker" and obj["state"] == "stopping":
        names.append("health")
    return names


def write_examples(recording: Path, out: Path) -> list[str]:
    written = []
    for message in Recording(recording).messages():
        obj = codecs.unpack(message.data)
        for name in choices(message.topic, obj["header"], obj):
            codecs.decode_any(message.data)  # a valid message, or this raises
            (out / f"{name}.msgpack").write_bytes(message.data)
            (out / f"{name}.json").write_text(json.dumps(codecs.to_jsonable(obj), indent=2) + "\n")
            written.append(name)
    return written


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("--data", required=True, help="the shared KITTI train data (../shared/kitti)")
    parser.add_argument(
        "--out", default=str(REPO / "schemas" / "examples"), help="examples folder (default: schemas/examples)"
    )
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        run = [sys.executable, "-m", "mot3d.cli", "run", "--data", args.data, "--seqs", SEQS, "--ego", "orbslam3"]
        subprocess.run([*run, "--out", tmp, "--quiet"], cwd=REPO, check=True, timeout=300)
        written = write_examples(Path(tmp) / "recording.mcap", Path(args.out))
    expected = {
        "detections",
        "detections_empty",
        "groundtruth",
        "ego_pose",
        "tracks",
        "end_of_stream",
        "source_switch",
        "stream_start",
        "metrics",
        "health",
    }
    if set(written) != expected or len(written) != len(expected):
        print(
            f"golden_examples: expected one message each of {sorted(expected)}, found {sorted(written)}",
            file=sys.stderr,
        )
        return 1
    print(f"golden_examples: wrote {', '.join(sorted(written))} to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
