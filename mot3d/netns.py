"""Test hosts on one machine: Linux network namespaces joined by a bridge (needs root).

`Namespaces(["lidar", "perception", "logging"])` makes one namespace per host and one "switch"
namespace holding a bridge; each host gets a veth pair to the bridge and the address
`10.231.0.<i+1>/24` inside its namespace (and `lo` up). Nothing is added to the machine's own
network namespace: every address lives inside namespaces made here, so traffic between the test
hosts never leaves them. Shared memory (/dev/shm) is common to all namespaces, which is why the
bus keeps zenoh's shared-memory transport off.

Names are `m3d<pid>-<host>`: leaving the `with` block (also on an exception) kills what still
runs inside them and deletes them; `clean_leftovers()` (called on entry) deletes those of
earlier runs whose process is gone (a run killed before it could clean up).
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time

PREFIX = "m3d"
SUBNET = "10.231.0"
_NAME = re.compile(rf"^{PREFIX}(\d+)-\S+")


def have_root() -> tuple[bool, str]:
    """(usable, why not): root and the `ip` tool with network namespaces."""
    if os.geteuid() != 0:
        return False, "needs root (network namespaces): run as root"
    try:
        subprocess.run(["ip", "netns", "list"], check=True, capture_output=True, timeout=10)
    except (OSError, subprocess.SubprocessError) as exc:
        return False, f"'ip netns' is not usable here ({exc})"
    return True, ""


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], check=check, capture_output=True, text=True, timeout=30)


def list_namespaces() -> list[str]:
    out = _ip("netns", "list", check=False).stdout
    return [line.split()[0] for line in out.splitlines() if line.strip()]


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clean_leftovers() -> list[str]:
    """Delete the namespaces of earlier runs (this prefix) whose creating process is gone."""
    removed = []
    for name in list_namespaces():
        match = _NAME.match(name)
        if match and int(match.group(1)) != os.getpid() and not _pid_alive(int(match.group(1))):
            _delete(name)
            removed.append(name)
    return removed


def pids_in(namespace: str) -> list[int]:
    out = _ip("netns", "pids", namespace, check=False).stdout
    return [int(p) for p in out.split() if p.isdigit()]


def signal_namespace(namespace: str, signum: int) -> list[int]:
    """Send `signum` to every process inside `namespace` (all were started there by us)."""
    pids = pids_in(namespace)
    for pid in pids:
        try:
            os.kill(pid, signum)
        except ProcessLookupError:
            pass
    return pids


def _delete(namespace: str) -> None:
    for _ in range(3):
        pids = signal_namespace(namespace, signal.SIGKILL)
        if not pids:
            break
        time.sleep(0.2)
    _ip("netns", "del", namespace, check=False)


class Namespaces:
    def __init__(self, hosts: list[str]):
        self.hosts = list(hosts)
        self.tag = f"{PREFIX}{os.getpid()}"
        self.names = {host: f"{self.tag}-{host}"[:40] for host in self.hosts}
        self.switch = f"{self.tag}-switch"
        self.addresses = {host: f"{SUBNET}.{i + 1}" for i, host in enumerate(self.hosts)}
        self.made: list[str] = []

    def __enter__(self) -> Namespaces:
        clean_leftovers()
        try:
            self._make()
        except BaseException:
            self.remove()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.remove()

    def _add(self, name: str) -> None:
        if name in list_namespaces():  # ours from a crashed earlier call in this process
            _delete(name)
        _ip("netns", "add", name)
        self.made.append(name)
        _ip("-n", name, "link", "set", "lo", "up")

    def _make(self) -> None:
        self._add(self.switch)
        _ip("-n", self.switch, "link", "add", "br0", "type", "bridge")
        _ip("-n", self.switch, "link", "set", "br0", "up")
        for i, host in enumerate(self.hosts):
            ns = self.names[host]
            self._add(ns)
            port = f"p{i}"
            _ip("-n", ns, "link", "add", "eth0", "type", "veth", "peer", "name", port, "netns", self.switch)
            _ip("-n", self.switch, "link", "set", port, "master", "br0")
            _ip("-n", self.switch, "link", "set", port, "up")
            _ip("-n", ns, "addr", "add", f"{self.addresses[host]}/24", "dev", "eth0")
            _ip("-n", ns, "link", "set", "eth0", "up")

    def command(self, host: str, argv: list[str]) -> list[str]:
        """`argv` run inside `host`'s namespace."""
        return ["ip", "netns", "exec", self.names[host], *argv]

    def remove(self) -> None:
        """Kill what runs inside our namespaces and delete them (idempotent)."""
        for name in reversed(self.made):
            _delete(name)
        self.made.clear()
