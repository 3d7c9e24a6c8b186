"""A deliberately broken detector: examples/python_detector.py's messages with one rule of the
contract broken, as a list (for the conformance rules) or published like the example (--break).

    python tests/broken_detector.py --break eos_key --data DIR --seqs 0007 --endpoint E --wait-for tracker
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import sys
from pathlib import Path

import msgpack

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "python_detector.py"
BREAKS = ("none", "eos_key", "empty_frames", "shared_seq", "stream", "yaw", "bbox2d")


def example():
    spec = importlib.util.spec_from_file_location("python_detector", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def messages(data: Path, seqs: list[str], name: str, broken: str) -> list[tuple[str, bytes]]:
    """(key, payload) in publishing order: the example's, with `broken` broken."""
    d = example()
    counts = d.frame_counts(data)
    out, shared = [], 0
    for seq in seqs:
        published = 0
        for f, fields in enumerate(d.sequence_frames(data, name, seq, counts[seq])):
            if broken == "empty_frames" and not fields["classes"]:
                continue  # "nothing detected, nothing to say"
            if broken == "yaw":  # yaw in [0, 2 pi): the same boxes, unwrapped
                fields["boxes"][:, 6] %= 2 * math.pi
            seq_number = shared if broken == "shared_seq" else published
            stream = seqs[0] if broken == "stream" else seq  # every header says the first stream
            payload = d.detections_payload(stream, f, seq_number, name, fields)
            if broken == "bbox2d":
                obj = msgpack.unpackb(payload)
                del obj["bbox2d"]
                payload = msgpack.packb(obj, use_bin_type=True)
            out.append((f"mot/{seq}/detections/{name}", payload))
            published, shared = published + 1, shared + 1
        eos_name = "detector" if broken == "eos_key" else name
        out.append((f"mot/{seq}/eos/{eos_name}", d.end_of_stream_payload(seq, name, counts[seq], seqs)))
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("--break", dest="broken", choices=BREAKS, required=True)
    parser.add_argument("--data", required=True)
    parser.add_argument("--seqs", required=True)
    parser.add_argument("--name", default="pointrcnn")
    parser.add_argument("--endpoint", required=True)
    parser.add_argument("--wait-for", default="tracker")
    args = parser.parse_args()
    d = example()
    payloads = messages(Path(args.data), args.seqs.split(","), args.name, args.broken)
    zenoh = d.zenoh
    session = zenoh.open(d.client_config(args.endpoint))
    token = session.liveliness().declare_token(f"mot/@alive/{args.name}")
    try:
        d.wait_for(session, [n for n in args.wait_for.split(",") if n], 60.0)
        publishers = {}
        for key, payload in payloads:
            if key not in publishers:
                publishers[key] = session.declare_publisher(
                    key, congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE
                )
            publishers[key].put(payload)
        for _ in session.get(f"mot/@flush/{args.name}", timeout=30.0):
            pass
    finally:
        token.undeclare()
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
