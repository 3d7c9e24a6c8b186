"""Keep idle CPUs from halting while a latency-critical run lasts (Linux PM QoS).

Why: on a virtual machine whose idle vCPUs halt (here: cpuidle driver haltpoll with guest polling
off), the first tens of microseconds of work after a wake-up run many times slower: a 50-step
Python loop takes 1.7 us on an awake CPU, 16 us after a 1 ms sleep and 35 us after 10 ms. A
pipeline at 10 Hz sleeps between frames, so every frame pays it in every node (measured with
`mot3d bench pipeline`: detections -> tracks p50 4.8 ms, 2.3 ms with the request held). Writing a
maximum wake-up latency to /dev/cpu_dma_latency and keeping the file open makes the kernel use
only idle states that wake that fast (0: polling) until the file is closed, by whatever end of the
process: the standard latency tuning (tuned's latency-performance profile). It costs power (idle
CPUs spin) and needs root, so it is off unless asked for.
"""

from __future__ import annotations

import contextlib
import logging
import os
import struct

from pipeline.errors import InputError

PM_QOS_DEVICE = "/dev/cpu_dma_latency"
log = logging.getLogger("mot3d.cpu_wakeup")


def add_argument(parser, scope: str) -> None:
    """`--cpu-wakeup-latency-us N`, as `mot3d run` and `mot3d bench pipeline` take it; `scope`:
    while what the request is held."""
    parser.add_argument(
        "--cpu-wakeup-latency-us",
        type=int,
        default=None,
        metavar="N",
        help=f"hold a CPU wake-up latency request of N us (Linux PM QoS, {PM_QOS_DEVICE}; needs root) {scope}, so "
        "idle CPUs do not halt (0 = they poll; costs power; default: no request)",
    )


@contextlib.contextmanager
def cpu_wakeup_latency(max_us: int | None, device: str = PM_QOS_DEVICE):
    """Hold a request that no CPU takes longer than `max_us` microseconds to wake while in the
    block (None: no request). Yields what was done, for the report: "held at N us",
    "not requested", or "unavailable (reason)" (the run goes on without it)."""
    if max_us is None:
        yield "not requested"
        return
    if max_us < 0:
        raise InputError(
            f"--cpu-wakeup-latency-us: a CPU wake-up latency is a non-negative number of microseconds, not {max_us}"
        )
    try:
        fd = os.open(device, os.O_WRONLY)
    except OSError as exc:
        log.warning("cannot request a CPU wake-up latency of %d us: %s: %s", max_us, device, exc.strerror)
        yield f"unavailable ({device}: {exc.strerror})"
        return
    try:
        os.write(fd, struct.pack("=i", max_us))
        yield f"held at {max_us} us ({device})"
    finally:
        os.close(fd)
