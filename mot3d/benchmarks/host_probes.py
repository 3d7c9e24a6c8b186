"""Clients that probe a secured multi-host bus from inside a test host (`mot3d bench hosts` and its
test run them with `ip netns exec`). Each prints JSON lines on stdout.

    python -m mot3d.benchmarks.host_probes no-cert ENDPOINT CA        a client without a certificate (TLS), and plain TCP
    python -m mot3d.benchmarks.host_probes inject ENDPOINT CERTS NAME STREAM N
                                              as NAME (a valid certificate), publish N detections on STREAM
    python -m mot3d.benchmarks.host_probes watch ENDPOINT CERTS SECONDS
                                              as the monitor: one line per change of the live nodes

They start with the hosts' launchers, so the router they probe may not listen yet: `no-cert` tries
once the router accepts TCP connections (a router not yet up refuses everyone, which proves
nothing), `inject` and `watch` retry their session while the router is not up; each waits at most
STARTUP_WAIT_S and says so when that ran out.
"""

from __future__ import annotations

import json
import socket
import sys
import time

import numpy as np

from pipeline import bus, codecs, security
from pipeline.roles import MONITOR

STARTUP_WAIT_S = 60.0  # for the router to come up, then for the node a probe waits for


def _open(endpoint: str, extra: dict) -> tuple[object | None, str]:
    try:
        return bus.open_client(endpoint, extra), ""
    except Exception as exc:  # zenoh.ZError: refused
        return None, bus.zenoh_reason(exc)


def _listening(endpoint: str, timeout: float) -> float | None:
    """Seconds until something accepted a TCP connection on the endpoint's address, None if
    nothing did within `timeout` s."""
    host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
    started = time.monotonic()
    while True:
        try:
            with socket.create_connection((host, int(port)), timeout=1.0):
                return time.monotonic() - started
        except OSError:  # refused (nobody listens yet) or timed out
            if time.monotonic() - started > timeout:
                return None
            time.sleep(0.2)


def no_certificate(endpoint: str, ca: str) -> dict:
    """Once the router listens: a TLS client with the right CA but no certificate of its own, then
    plain TCP, each tried once."""
    waited = _listening(endpoint, STARTUP_WAIT_S)
    if waited is None:
        untried = f"not tried: nothing listened on {endpoint} within {STARTUP_WAIT_S:.0f} s"
        return {"tls_without_certificate": untried, "plain_tcp": untried}
    out = {"router_listening_after_s": round(waited, 2)}
    session, error = _open(endpoint, {"transport/link/tls/root_ca_certificate": ca})
    out["tls_without_certificate"] = "connected" if session else f"refused ({error})"
    if session:
        session.close()
    tcp = "tcp/" + endpoint.split("/", 1)[1]
    session, error = _open(tcp, {})
    out["plain_tcp"] = "connected" if session else f"refused ({error})"
    if session:
        session.close()
    return out


def inject(endpoint: str, certs: str, name: str, stream: str, n: int, wait_for: str = "tracker") -> dict:
    """As `name` (its valid certificate), once `wait_for` is alive, publish `n` detections (one
    box each) on mot/<stream>/detections/pointrcnn: what a stolen or misused tracker certificate
    would try. The access control must drop them."""
    from mot3d.commands.monitor import connect

    deadline = time.monotonic() + STARTUP_WAIT_S
    try:  # the router may still be starting
        session = connect(endpoint, STARTUP_WAIT_S, security.tls_settings(certs, name, listen=False))
    except ConnectionError as exc:  # the router never let it in: was it up at all?
        return {"connected": False, "error": str(exc), "router_listening": _listening(endpoint, 1.0) is not None}
    try:
        while not list(session.liveliness().get(f"{bus.ALIVE_PREFIX}/{wait_for}", timeout=1.0)):
            if time.monotonic() > deadline:
                return {"connected": True, "error": f"{wait_for} not alive within {STARTUP_WAIT_S:.0f} s"}
            time.sleep(0.05)
        publisher = bus.Publisher(session, bus.detections_key(stream, "pointrcnn"), reliable=True)
        box = np.array([[10.0, 0.0, 0.0, 4.0, 1.8, 1.5, 0.0]])
        for frame in range(n):
            header = codecs.Header(
                codecs.Detections.SCHEMA, codecs.Detections.VERSION, stream, frame, time.time_ns(), 0, name, "ego"
            )
            publisher.put(codecs.Detections(header, box, np.ones(1), ["Car"], bbox2d=np.zeros((1, 4))))
            time.sleep(0.01)
        for _ in session.get(f"{bus.FLUSH_PREFIX}/{name}", timeout=5):
            pass
    finally:
        session.close()
    return {"connected": True, "published": n}


def watch(endpoint: str, certs: str, seconds: float) -> None:
    """As the monitor, print {"t": unix time, "alive": [...], "health": [...]} whenever the nodes it
    sees alive, or with a health message, change."""
    from mot3d.commands.monitor import BusFeed, connect
    from mot3d.monitor_view import MonitorState

    try:  # the router may still be starting
        session = connect(endpoint, STARTUP_WAIT_S, security.tls_settings(certs, MONITOR, listen=False))
    except ConnectionError as exc:
        print(json.dumps({"error": str(exc)}), flush=True)
        return
    state, feed, shown = MonitorState(), BusFeed(session, None), None
    deadline = time.monotonic() + seconds
    try:
        while time.monotonic() < deadline:
            feed.pump(state, 0.02)
            alive = sorted(n for n, s in state.nodes.items() if s.alive)
            health = sorted(n for n, s in state.nodes.items() if s.health is not None)
            if (alive, health) != shown:
                shown = (alive, health)
                print(json.dumps({"t": time.time(), "alive": alive, "health": health}), flush=True)
    finally:
        feed.close()
        session.close()


def main(argv: list[str]) -> int:
    what, args = argv[0], argv[1:]
    if what == "no-cert":
        print(json.dumps(no_certificate(*args)), flush=True)
    elif what == "inject":
        print(json.dumps(inject(args[0], args[1], args[2], args[3], int(args[4]))), flush=True)
    elif what == "watch":
        watch(args[0], args[1], float(args[2]))
    else:
        print(f"unknown probe {what}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
