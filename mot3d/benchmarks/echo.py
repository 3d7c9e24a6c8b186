"""The latency floor of this machine for `mot3d bench pipeline`: the pipeline's topology with no work.

A source process publishes a detections-sized payload carrying its publish time at the replay
rate; an echo process republishes every payload it receives; a subscriber on the hub session
takes the echoes. Source -> hub -> echo -> hub -> subscriber is the path of
detector_replay -> hub -> tracker -> hub -> collector, with the same sessions, transport (the
Unix socket beside the hub that a launcher's nodes connect to), delivery (RELIABLE + BLOCK) and
rate, so the difference between the two latencies is what the pipeline
itself adds. `sleep_overshoot` measures the scheduling delays of the machine, in one process.
"""

from __future__ import annotations

import argparse
import struct
import subprocess
import sys
import time

import numpy as np

from pipeline import bus

IN_KEY = "mot/@bench/echo/in"
OUT_KEY = "mot/@bench/echo/out"
PAYLOAD_BYTES = 2_000  # about a detections message of a KITTI frame (three classes)


def echo_latency_ms(rate: float, frames: int) -> np.ndarray:
    """Per payload, publish -> echo received on the hub session, in ms."""
    hub, endpoint = bus.open_hub_for_local_nodes(bus.free_endpoint())  # as a launcher's nodes connect
    import zenoh  # after the bus opened a session: it set zenoh's runtime up

    latencies: list[float] = []

    def on_echo(sample) -> None:
        latencies.append((time.time_ns() - struct.unpack_from("<q", sample.payload.to_bytes())[0]) / 1e6)

    subscriber = hub.declare_subscriber(OUT_KEY, zenoh.handlers.Callback(on_echo, indirect=False))
    command = [sys.executable, "-m", "mot3d.benchmarks.echo", "--endpoint", endpoint]
    processes = [subprocess.Popen(command + ["--role", "echo"])]
    try:
        bus.BusNode("bench_echo_probe", session=hub, announce=False).wait_for(["bench_echo"], 60)
        bus.batch_transmit_threads()  # the hub's, started with the echo's link, as a launcher does
        processes.append(subprocess.Popen(command + ["--role", "source", "--rate", str(rate), "--frames", str(frames)]))
        deadline = time.monotonic() + frames / rate + 60
        while len(latencies) < frames and time.monotonic() < deadline and processes[-1].poll() is None:
            time.sleep(0.05)
    finally:
        for process in processes:
            process.kill()
            process.wait()
        subscriber.undeclare()
        hub.close()
    if len(latencies) != frames:
        raise RuntimeError(f"echo baseline: {len(latencies)} of {frames} payloads came back")
    return np.array(latencies)


def sleep_overshoot_ms(seconds: float, sleep_s: float = 0.001, clock=time.perf_counter, sleep=time.sleep) -> np.ndarray:
    """How much later than asked `sleep(sleep_s)` returns, in ms, over `seconds` of `clock`."""
    out = []
    end = clock() + seconds
    while (start := clock()) < end:
        sleep(sleep_s)
        out.append((clock() - start - sleep_s) * 1e3)
    return np.array(out)


def run_source(endpoint: str, rate: float, frames: int) -> None:
    """Publish `frames` stamped payloads at `rate`, then wait to be stopped (closing the session
    could drop what is still queued)."""
    session = bus.open_client(endpoint)
    publisher = session.declare_publisher(IN_KEY, **bus.delivery_options(reliable=True))
    time.sleep(0.5)  # the echo's subscription reaches this session through the hub
    padding = bytes(PAYLOAD_BYTES - 8)
    start = time.monotonic()
    for i in range(frames):
        delay = start + i / rate - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        publisher.put(struct.pack("<q", time.time_ns()) + padding)
    while True:
        time.sleep(3600)


def run_echo(endpoint: str) -> None:
    session = bus.open_client(endpoint)
    import zenoh  # after the bus opened a session: it set zenoh's runtime up

    publisher = session.declare_publisher(OUT_KEY, **bus.delivery_options(reliable=True))
    handler = zenoh.handlers.Callback(lambda sample: publisher.put(sample.payload.to_bytes()), indirect=False)
    subscriber = session.declare_subscriber(IN_KEY, handler)
    token = session.liveliness().declare_token(
        f"{bus.ALIVE_PREFIX}/bench_echo"
    )  # after the subscription: nothing is missed
    try:
        while True:
            time.sleep(3600)
    finally:
        token.undeclare()
        subscriber.undeclare()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m mot3d.benchmarks.echo", description=__doc__.strip().splitlines()[0])
    p.add_argument("--role", required=True, choices=["source", "echo"])
    p.add_argument("--endpoint", required=True)
    p.add_argument("--rate", type=float, default=10.0)
    p.add_argument("--frames", type=int, default=300)
    args = p.parse_args(argv)
    if args.role == "source":
        run_source(args.endpoint, args.rate, args.frames)
    else:
        run_echo(args.endpoint)
    return 0


if __name__ == "__main__":
    sys.exit(main())
