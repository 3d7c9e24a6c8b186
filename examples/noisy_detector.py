"""A detector of its own: republishes another source's detections, perturbed, as a new source.

    python examples/noisy_detector.py --input pointrcnn --output noisy --endpoint tcp/127.0.0.1:7447 \
        [--switch-tracker tracker --switch-at-frame 80]

It subscribes to mot/*/detections/<input>, and per frame drops each detection with probability
--drop, moves the boxes by Gaussian noise (--sigma metres in x, y, z; --yaw-sigma radians) and
lowers the scores by --score-drop, then publishes the frame on mot/<stream>/detections/<output>
with the input's timestamp. It ends each stream after the input's producer (--eos-from) ended it,
forwarding the end as mot/<stream>/eos/<name>, so a tracker that follows this detector can wait
for it (tracker --eos-from <name>). With --switch-tracker, once it has published frame
--switch-at-frame of a stream it asks that tracker to switch to <output> (pipeline/control.py):
the detector swap happens mid-run, from another program, without restarting anything.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from dataclasses import dataclass

import numpy as np

from pipeline import bus, codecs, control

log = logging.getLogger("mot3d.noisy_detector")


@dataclass
class NoiseConfig:
    sigma: float = 0.3  # m, per axis of the box centre
    yaw_sigma: float = 0.1  # rad
    drop: float = 0.2  # probability of dropping a detection
    score_drop: float = 0.5  # subtracted from every score
    seed: int = 0


def perturb(dets: codecs.Detections, noise: NoiseConfig, rng: np.random.Generator) -> dict:
    """The Detections fields of a noisier detector's view of the same frame."""
    keep = rng.random(len(dets.classes)) >= noise.drop
    boxes = dets.boxes[keep].copy()
    boxes[:, 0:3] += rng.normal(0.0, noise.sigma, (len(boxes), 3))
    boxes[:, 6] += rng.normal(0.0, noise.yaw_sigma, len(boxes))
    out = dict(
        boxes=boxes, scores=dets.scores[keep] - noise.score_drop, classes=[c for c, k in zip(dets.classes, keep) if k]
    )
    for name in ("bbox2d", "alpha"):
        value = getattr(dets, name)
        out[name] = None if value is None else value[keep]
    return out


def run(args) -> int:
    noise = NoiseConfig(args.sigma, args.yaw_sigma, args.drop, args.score_drop, args.seed)
    rng = np.random.default_rng(noise.seed)
    node = bus.BusNode(args.name, args.endpoint)
    node.subscribe(bus.detections_key("*", args.input), codecs.Detections)
    node.subscribe(bus.eos_key("*", args.eos_from), codecs.EndOfStream)
    ended: set[str] = set()
    expected: set[str] | None = None
    switched = args.switch_tracker is None
    try:
        log.info(
            "republishing detections/%s as detections/%s (sigma %.2f m, drop %.0f%%)",
            args.input,
            args.output,
            noise.sigma,
            100 * noise.drop,
        )
        while expected is None or not expected <= ended:
            received = node.receive(timeout=1.0)
            if received is None:
                continue
            message = received.message
            h = message.header
            if isinstance(message, codecs.EndOfStream):
                ended.add(h.stream)
                expected = set(message.streams)
                node.publish(
                    bus.eos_key(h.stream, node.name),
                    codecs.EndOfStream(
                        node.header(codecs.EndOfStream, h.stream, -1), frames=message.frames, streams=message.streams
                    ),
                )
                continue
            node.publish(
                bus.detections_key(h.stream, args.output),
                codecs.Detections(
                    node.header(codecs.Detections, h.stream, h.frame, h.stamp_ns), **perturb(message, noise, rng)
                ),
            )
            if not switched and h.frame >= args.switch_at_frame:
                reply = control.request_switch(node.session, args.switch_tracker, args.output)
                log.info(
                    "asked %s to switch to detections/%s after frame %d of %s; reply: %s",
                    args.switch_tracker,
                    args.output,
                    h.frame,
                    h.stream,
                    json.dumps(reply),
                )
                switched = True
    finally:
        node.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    d = NoiseConfig()
    p.add_argument("--input", default="pointrcnn", help="detection source to perturb (default: pointrcnn)")
    p.add_argument("--output", default="noisy", help="detection source to publish as (default: noisy)")
    p.add_argument("--sigma", type=float, default=d.sigma, help=f"box centre noise per axis, m (default: {d.sigma})")
    p.add_argument("--yaw-sigma", type=float, default=d.yaw_sigma, help=f"yaw noise, rad (default: {d.yaw_sigma})")
    p.add_argument(
        "--drop", type=float, default=d.drop, help=f"probability of dropping a detection (default: {d.drop})"
    )
    p.add_argument(
        "--score-drop", type=float, default=d.score_drop, help=f"subtracted from the scores (default: {d.score_drop})"
    )
    p.add_argument("--seed", type=int, default=d.seed, help=f"noise seed (default: {d.seed})")
    p.add_argument(
        "--eos-from", default="detector_replay", help="node whose end of stream ends ours (default: detector_replay)"
    )
    p.add_argument("--switch-tracker", default=None, help="tracker node to switch to --output mid-run (default: none)")
    p.add_argument(
        "--switch-at-frame", type=int, default=80, help="frame after which to ask for the switch (default: 80)"
    )
    bus.add_node_arguments(p, "noisy_detector")
    args = p.parse_args(argv)
    bus.setup_node_logging()
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
