"""Helpers (no tests) for the recording, replay, swap and monitor tests: a real Zenoh hub on a
free loopback port, node processes started with `python -m`, and reading recordings."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

from pipeline import bus, codecs
from pipeline.mcap_io import Recording

REPO = Path(__file__).resolve().parents[1]
# the hub of these tests runs in the pytest process: give it the bus's router runtime even if a
# test imported zenoh before any session was opened (pipeline.bus sets it on its first use)
os.environ.setdefault("ZENOH_RUNTIME", bus.ZENOH_RUNTIME)


@contextmanager
def hub():
    """Yields the endpoint of a router session listening on 127.0.0.1 (a free port)."""
    endpoint = bus.free_endpoint()
    session = bus.open_hub(endpoint)
    try:
        yield endpoint
    finally:
        session.close()


class Processes:
    """Child processes of one test; every one still running at the end is killed."""

    def __init__(self, log_dir: Path):
        self.log_dir = log_dir
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, name: str, *argv: str) -> subprocess.Popen:
        log = open(self.log_dir / f"{name}.log", "w")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        proc = subprocess.Popen([sys.executable, *argv], stdout=log, stderr=subprocess.STDOUT, cwd=REPO, env=env)
        self.procs[name] = proc
        return proc

    def node(self, name: str, module: str, endpoint: str, *args: str) -> subprocess.Popen:
        return self.start(name, "-m", f"nodes.{module}", "--endpoint", endpoint, "--name", name, *args)

    def wait(self, name: str, timeout: float = 60.0) -> int:
        code = self.procs[name].wait(timeout)
        assert code == 0, f"{name} exited with {code}:\n{self.log(name)}"
        return code

    def stop(self, name: str, timeout: float = 20.0) -> int:
        self.procs[name].send_signal(signal.SIGTERM)
        return self.wait(name, timeout)

    def log(self, name: str) -> str:
        return (self.log_dir / f"{name}.log").read_text()

    def kill_all(self) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait(5)


def wait_alive(endpoint: str, names: list[str], timeout: float = 30.0) -> None:
    """Block until the named nodes' liveliness tokens are up (seen from a probe session)."""
    probe = bus.BusNode("test_probe", endpoint)
    try:
        probe.wait_for(names, timeout)
    finally:
        probe.close()


def recorded(path: Path, topic_prefix: str = "") -> list:
    """(topic, decoded message) of every recorded message whose topic starts with the prefix."""
    return [
        (m.topic, codecs.decode(codecs.MESSAGE_TYPES[m.schema_name], m.data))
        for m in Recording(path).messages()
        if m.topic.startswith(topic_prefix)
    ]


def recorded_payloads(path: Path, topic_prefix: str = "") -> list[tuple[str, bytes]]:
    return [(m.topic, m.data) for m in Recording(path).messages() if m.topic.startswith(topic_prefix)]


def wait_until(condition, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(0.05)
