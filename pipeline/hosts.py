"""Several hosts in one launch file: each host's router, how its nodes reach it, and who is lost.

    hosts: {lidar: 10.231.0.1, perception: 10.231.0.2, logging: 10.231.0.3}
    port: 7447                  # every host's router listens on <address>:<port>
    lease_s: 3                  # a host silent this long is lost (its nodes show dead)
    security: {certs: DIR}      # mutual TLS + generated access control (pipeline/security.py)
    nodes:
      - {name: tracker, node: tracker, host: perception}

`mot3d launch FILE --host NAME` runs that host's router — listening on its address, connected to
the routers of the hosts listed before it (so every pair of hosts has one link, and a host may
start in any order: a router retries its connections) — and that host's nodes as clients of it.
Multicast scouting and gossip are off: the links are exactly those of the file. Node liveliness
and health reach every host over the routers. Each router holds a liveliness token
`mot/@hosts/<name>`; `HostWatch` follows the others' and reports a host whose token vanished (its
router left, or sent nothing within the lease): that host's nodes are dead on every other host.

The lease (`transport/link/tx/lease`, with 4 keep-alives per lease) is set on routers and
clients: zenoh's default of 10 s would leave a vanished host's nodes shown alive that long.
"""

from __future__ import annotations

import ipaddress
import threading
from dataclasses import dataclass, field

from pipeline import bus, roles, security

HOSTS_PREFIX = "mot/@hosts"
DEFAULT_PORT = 7447
DEFAULT_LEASE_S = 3.0
KEEP_ALIVES_PER_LEASE = 4


@dataclass
class HostsConfig:
    """The `hosts`, `port`, `lease_s` and `security` entries of a launch file."""

    hosts: dict[str, str] = field(default_factory=dict)  # name -> address
    port: int = DEFAULT_PORT
    lease_s: float = DEFAULT_LEASE_S
    certs: str | None = None  # security: the certificates folder

    @classmethod
    def parse(cls, raw: dict, where: str) -> HostsConfig:
        """From a launch file's top level; ValueError naming the entry."""
        hosts = raw.get("hosts") or {}
        if not isinstance(hosts, dict):
            raise ValueError(f"{where}: 'hosts' must map host names to addresses")
        for name, address in hosts.items():
            try:
                ipaddress.ip_address(str(address))
            except ValueError:
                raise ValueError(f"{where}: hosts.{name}: '{address}' is not an IP address") from None
        security_block = raw.get("security")
        certs = None
        if security_block is not None:
            if not isinstance(security_block, dict) or set(security_block) != {"certs"}:
                raise ValueError(f"{where}: 'security' is a mapping with 'certs' (the certificates folder)")
            if not hosts:
                raise ValueError(f"{where}: 'security' needs 'hosts' (the routers it secures)")
            certs = str(security_block["certs"])
        try:
            port, lease = int(raw.get("port", DEFAULT_PORT)), float(raw.get("lease_s", DEFAULT_LEASE_S))
        except (TypeError, ValueError):
            raise ValueError(f"{where}: 'port' must be an integer and 'lease_s' a number of seconds") from None
        if lease <= 0:
            raise ValueError(f"{where}: 'lease_s' must be positive")
        return cls({str(k): str(v) for k, v in hosts.items()}, port, lease, certs)

    @property
    def secure(self) -> bool:
        return self.certs is not None

    def endpoint(self, host: str) -> str:
        return f"{'tls' if self.secure else 'tcp'}/{self.hosts[host]}:{self.port}"

    def lease_settings(self) -> dict[str, object]:
        lease_ms = int(self.lease_s * 1000)
        return {"transport/link/tx/lease": lease_ms, "transport/link/tx/keep_alive": KEEP_ALIVES_PER_LEASE}

    def router_settings(self, host: str, clients: dict[str, roles.Access]) -> dict[str, object]:
        """Zenoh config entries of `host`'s router (its listen endpoint is given separately):
        connections to the routers listed before it, the lease, and with security its
        certificate and the access control of its clients (`clients`: name -> keys)."""
        names = list(self.hosts)
        out: dict[str, object] = {
            "connect/endpoints": [self.endpoint(h) for h in names[: names.index(host)]],
            "scouting/gossip/enabled": False,
            **self.lease_settings(),
        }
        if self.secure:
            out.update(security.tls_settings(self.certs, host, listen=True))
            out["access_control"] = security.access_control(
                {**clients, roles.MONITOR: roles.monitor()}, [h for h in names if h != host]
            )
        return out

    def client_settings(self, name: str) -> dict[str, object]:
        """Config entries of a client (node, monitor) called `name` of one of the hosts' routers."""
        out = self.lease_settings()
        if self.secure:
            out.update(security.tls_settings(self.certs, name, listen=False))
        return out


class HostWatch:
    """Announces this host (a liveliness token on its router) and follows the other hosts'
    tokens: `on_event(text)` is told when one comes up and when one is lost."""

    def __init__(self, session, host: str, hosts: list[str], on_event):
        self.host = host
        self.expected = [h for h in hosts if h != host]
        self.up: set[str] = set()
        self.lost: list[str] = []
        self._on_event = on_event
        self._lock = threading.Lock()
        self.finished: set[str] = set()
        self._session = session
        self._token = session.liveliness().declare_token(f"{HOSTS_PREFIX}/{host}")
        self._subscriber = session.liveliness().declare_subscriber(f"{HOSTS_PREFIX}/*", self._on_token, history=True)
        self._finishing = session.declare_subscriber(f"{HOSTS_PREFIX}/*", self._on_finished)

    def _on_finished(self, sample) -> None:
        with self._lock:
            self.finished.add(str(sample.key_expr).rsplit("/", 1)[1])

    def _on_token(self, sample) -> None:
        zenoh = bus._zenoh()
        name = str(sample.key_expr).rsplit("/", 1)[1]
        if name == self.host:
            return
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.up.add(name)
                self._on_event(f"host {name} is up")
            elif name in self.up:
                self.up.discard(name)
                if name in self.finished:
                    self._on_event(f"host {name} finished")
                else:
                    self.lost.append(name)
                    self._on_event(f"host {name} lost: its router left or sent nothing within the lease")

    def close(self) -> None:
        """Leave: the others are told this host finished (not lost)."""
        self._session.put(f"{HOSTS_PREFIX}/{self.host}", b"finished")
        self._finishing.undeclare()
        self._subscriber.undeclare()
        self._token.undeclare()
