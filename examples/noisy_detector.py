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

import json
import logging
import sys
from dataclasses import dataclass

import numpy as np

from pipeline import bus, codecs, control
from pipeline.config import NodeSettings, setting

log = logging.getLogger("mot3d.noisy_detector")


@dataclass(frozen=True, kw_only=True)
class NoisyDetectorConfig(NodeSettings):
    name: str = setting("noisy_detector", "node name on the bus")
    input: str = setting("pointrcnn", "detection source to perturb")
    output: str = setting("noisy", "detection source to publish as")
    sigma: float = setting(0.3, "box centre noise per axis, m")
    yaw_sigma: float = setting(0.1, "yaw noise, rad")
    drop: float = setting(0.2, "probability of dropping a detection")
    score_drop: float = setting(0.5, "subtracted from every score")
    seed: int = setting(0, "noise seed")
    eos_from: str = setting("detector_replay", "node whose end of stream ends ours")
    switch_tracker: str | None = setting(None, "tracker node to switch to --output mid-run")
    switch_at_frame: int = setting(80, "frame after which to ask for the switch")


def perturb(dets: codecs.Detections, noise: NoisyDetectorConfig, rng: np.random.Generator) -> dict:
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


class NoisyDetector(bus.NodeLogic):
    def __init__(self, config: NoisyDetectorConfig, node: bus.BusNode):
        self.config = config
        self.node = node
        self.rng = np.random.default_rng(config.seed)
        self.ended: set[str] = set()
        self.expected: set[str] | None = None
        self.switched = config.switch_tracker is None

    def subscribe(self) -> None:
        self.node.subscribe(bus.detections_key("*", self.config.input), codecs.Detections)
        self.node.subscribe(bus.eos_key("*", self.config.eos_from), codecs.EndOfStream)

    def done(self) -> bool:
        return self.expected is not None and self.expected <= self.ended

    def handle(self, received: bus.Received) -> None:
        node, cfg, message = self.node, self.config, received.message
        h = message.header
        if isinstance(message, codecs.EndOfStream):
            self.ended.add(h.stream)
            self.expected = set(message.streams)
            eos = codecs.EndOfStream(node.header(codecs.EndOfStream, h.stream, -1), message.frames, message.streams)
            node.publish(bus.eos_key(h.stream, node.name), eos)
            return
        fields = perturb(message, cfg, self.rng)
        node.publish(
            bus.detections_key(h.stream, cfg.output),
            codecs.Detections(
                node.header(codecs.Detections, h.stream, h.frame, h.stamp_ns, source=cfg.output), **fields
            ),
        )
        if not self.switched and h.frame >= cfg.switch_at_frame:
            reply = control.request_switch(node.session, cfg.switch_tracker, cfg.output)
            log.info(
                "asked %s to switch to detections/%s after frame %d of %s; reply: %s",
                cfg.switch_tracker,
                cfg.output,
                h.frame,
                h.stream,
                json.dumps(reply),
            )
            self.switched = True


def run(config: NoisyDetectorConfig) -> int:
    node = bus.BusNode(config.name, config.endpoint, announce=False, trace=config.trace)
    log.info(
        "republishing detections/%s as detections/%s (sigma %.2f m, drop %.0f%%)",
        config.input,
        config.output,
        config.sigma,
        100 * config.drop,
    )
    return bus.run_node(node, NoisyDetector(config, node))


def main(argv: list[str] | None = None) -> int:
    return bus.node_main("noisy_detector", __doc__, NoisyDetectorConfig, run, argv)


if __name__ == "__main__":
    sys.exit(main())
