"""A mot3d detector written from schemas/README.md alone: zenoh, msgpack and numpy, no mot3d imports.

    python examples/python_detector.py --data ../shared/kitti --seqs 0000,0007 \
        --name pointrcnn --endpoint tcp/127.0.0.1:7447 --wait-for tracker,evaluator

It "detects" by reading the AB3DMOT detection files DIR/detections/<detections>_<Category>/SSSS.txt
(schemas/README.md section 16) and publishes, per stream and frame, one mot3d.detections
message on mot/<stream>/detections/<name>, then the stream's end on mot/<stream>/eos/<name>
(the ten steps of section 1). Run the tracker with `--detector <name> --eos-from <name>`, e.g.
`mot3d run --data DIR --external-detector <name> --endpoint ...`, or check it with
`mot3d conformance --detector <name> --command "python examples/python_detector.py ... --endpoint {endpoint}"`.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import msgpack
import numpy as np
import zenoh

CATEGORIES = ("Car", "Pedestrian", "Cyclist")  # the order `mot3d track` uses (section 16)
PI = math.pi


def client_config(endpoint: str) -> zenoh.Config:
    """Section 2: client mode, the hub's endpoint, no multicast scouting, no shared memory."""
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps("client"))
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("transport/shared_memory/enabled", "false")
    return config


# -- reading the KITTI files (section 16) --------------------------------------------------------


def frame_counts(data: Path) -> dict[str, int]:
    for path in (data / "seqmap.txt", data / "reference" / "seqmap.train.txt"):
        if path.is_file():
            counts = {}
            for number, line in enumerate(path.read_text().splitlines(), start=1):
                fields = line.split()
                if not fields:
                    continue
                if len(fields) != 4 or not fields[3].isdigit():
                    raise SystemExit(f"{path}:{number}: expected '<seq> empty 000000 <frames>'")
                counts[fields[0]] = int(fields[3])
            return counts
    raise SystemExit(f"{data}: no seqmap.txt or reference/seqmap.train.txt (the frame count of each sequence)")


def read_rows(path: Path) -> np.ndarray:
    """The detection file's rows (M, 15), in file order; float64 parsed from the text."""
    rows = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        fields = line.split(",")
        try:
            values = [float(v) for v in fields]
        except ValueError:
            values = []
        if len(values) != 15 or not all(math.isfinite(v) for v in values):
            raise SystemExit(f"{path}:{number}: expected 15 numbers frame,type,x1,y1,x2,y2,score,h,w,l,x,y,z,ry,alpha")
        rows.append(values)
    return np.array(rows, dtype=np.float64).reshape(-1, 15)


def wrap(a: np.ndarray) -> np.ndarray:
    """Section 7: ((a + pi) mod 2pi) - pi with the floor modulo (numpy's %): [-pi, pi)."""
    return (a + PI) % (2.0 * PI) - PI


def ego_boxes(rows: np.ndarray) -> np.ndarray:
    """KITTI camera boxes (h w l, bottom centre x y z, ry) -> ego boxes x y z l w h yaw (section 7)."""
    h, w, l, xc, yc, zc, ry = (rows[:, i] for i in range(7, 14))
    return np.stack([zc, -xc, -yc + h / 2.0, l, w, h, wrap(-ry - PI / 2.0)], axis=1)


def sequence_frames(data: Path, detections: str, seq: str, n_frames: int) -> list[dict]:
    """Per frame the detections fields: rows of Car, then Pedestrian, then Cyclist, each in file order."""
    per_category = []
    for category in CATEGORIES:
        path = data / "detections" / f"{detections}_{category}" / f"{seq}.txt"
        if not path.is_file():
            raise SystemExit(f"{path}: no such file")
        rows = read_rows(path)
        if len(rows) and rows[:, 0].max() >= n_frames:
            raise SystemExit(f"{path}: frame {int(rows[:, 0].max())} is beyond the sequence's {n_frames} frames")
        per_category.append((category, rows))
    frames = []
    for f in range(n_frames):
        chosen = [(c, rows[rows[:, 0] == f]) for c, rows in per_category]
        rows = np.concatenate([r for _, r in chosen])
        frames.append(
            {
                "boxes": ego_boxes(rows),
                "scores": rows[:, 6].copy(),
                "classes": [c for c, r in chosen for _ in range(len(r))],
                "bbox2d": rows[:, 2:6].copy(),
                "alpha": rows[:, 14].copy(),
            }
        )
    return frames


# -- the messages (sections 4, 5, 6) ------------------------------------------------------------


def array(values: np.ndarray) -> dict:
    values = np.ascontiguousarray(values, dtype="<f8")
    return {"dtype": "float64", "shape": list(values.shape), "data": values.tobytes()}


def header(schema: str, stream: str, frame: int, seq: int, source: str, frame_id: str) -> dict:
    return {
        "schema": schema,
        "version": 1,
        "stream": stream,
        "frame": frame,
        "stamp_ns": time.time_ns(),
        "seq": seq,
        "source": source,
        "frame_id": frame_id,
    }


def detections_payload(stream: str, frame: int, seq: int, source: str, fields: dict) -> bytes:
    message = {
        "header": header("mot3d.detections", stream, frame, seq, source, "ego"),
        "boxes": array(fields["boxes"].reshape(-1, 7)),
        "scores": array(fields["scores"]),
        "classes": fields["classes"],
        "bbox2d": array(fields["bbox2d"].reshape(-1, 4)),
        "alpha": array(fields["alpha"]),
    }
    return msgpack.packb(message, use_bin_type=True)


def end_of_stream_payload(stream: str, source: str, frames: int, streams: list[str]) -> bytes:
    message = {
        "header": header("mot3d.end_of_stream", stream, -1, 0, source, "none"),
        "frames": frames,
        "streams": streams,
    }
    return msgpack.packb(message, use_bin_type=True)


# -- the bus (sections 2, 9, 12) ----------------------------------------------------------------


def alive(session: zenoh.Session, node: str) -> bool:
    return any(reply.ok is not None for reply in session.liveliness().get(f"mot/@alive/{node}", timeout=1.0))


def wait_for(session: zenoh.Session, nodes: list[str], timeout: float) -> None:
    deadline = time.monotonic() + timeout
    missing = list(nodes)
    while missing:
        missing = [n for n in missing if not alive(session, n)]
        if missing and time.monotonic() > deadline:
            raise SystemExit(f"python_detector: node(s) {', '.join(missing)} did not come up within {timeout:.0f} s")
        if missing:
            time.sleep(0.02)


def publish(args: argparse.Namespace) -> int:
    data = Path(args.data)
    counts = frame_counts(data)
    seqs = [s for s in args.seqs.split(",") if s] if args.seqs else sorted(counts)
    unknown = [s for s in seqs if s not in counts]
    if unknown:
        raise SystemExit(f"python_detector: sequence(s) {', '.join(unknown)} not in the seqmap of {data}")
    streams = {seq: sequence_frames(data, args.detections or args.name, seq, counts[seq]) for seq in seqs}
    session = zenoh.open(client_config(args.endpoint))
    token = session.liveliness().declare_token(f"mot/@alive/{args.name}")
    try:
        wait_for(session, [n for n in args.wait_for.split(",") if n], args.wait_timeout)
        options = dict(congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE)
        for seq, frames in streams.items():
            detections = session.declare_publisher(f"mot/{seq}/detections/{args.name}", **options)
            for f, fields in enumerate(frames):  # seq counts per key: here it equals the frame
                detections.put(detections_payload(seq, f, f, args.name, fields))
            eos = session.declare_publisher(f"mot/{seq}/eos/{args.name}", **options)
            eos.put(end_of_stream_payload(seq, args.name, len(frames), seqs))
            print(f"python_detector: published {seq}: {len(frames)} frames", flush=True)
        for _ in session.get(f"mot/@flush/{args.name}", timeout=30.0):  # flush: ends once the hub routed all of it
            pass
    finally:
        token.undeclare()
        session.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("--data", required=True, help="KITTI-layout folder (detections/, seqmap)")
    parser.add_argument("--seqs", default=None, help="comma-separated sequences (default: every one of the seqmap)")
    parser.add_argument(
        "--name",
        default="pointrcnn",
        help="this detector's name S: its keys, token and header.source (default: pointrcnn)",
    )
    parser.add_argument(
        "--detections", default=None, help="detection files DIR/detections/<this>_<Category>/ (default: --name)"
    )
    parser.add_argument(
        "--endpoint", default="tcp/127.0.0.1:7447", help="the hub's endpoint (default: tcp/127.0.0.1:7447)"
    )
    parser.add_argument(
        "--wait-for", default="tracker", help="nodes to wait for before the first frame (default: tracker)"
    )
    parser.add_argument("--wait-timeout", type=float, default=60.0, help="seconds (default: 60)")
    return publish(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
