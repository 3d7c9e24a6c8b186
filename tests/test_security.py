"""The generated access control and certificates, checked as data (no processes): default deny,
each client only its role's keys, routers trusted; certificates name what the ACL matches."""

from __future__ import annotations

from pathlib import Path

import pytest
from cryptography import x509

from mot3d.certs import make_certificates
from mot3d.node_settings import settings_of
from pipeline.hosts import HostsConfig
from pipeline.launcher import load_launch_file
from pipeline.roles import MONITOR, Access

REPO = Path(__file__).resolve().parents[1]


def rules_of(acl: dict, subject: str) -> list[dict]:
    (policy,) = [p for p in acl["policies"] if p["subjects"] == [subject]]
    return [r for r in acl["rules"] if r["id"] in policy["rules"]]


def allowed(rules: list[dict], message: str, flow: str) -> set[str]:
    return {k for r in rules if message in r["messages"] and flow in r["flows"] for k in r["key_exprs"]}


def test_each_router_allows_its_clients_only_their_keys(tmp_path):
    config = load_launch_file(REPO / "launch" / "three_hosts.yaml", settings_of, {"data": "d", "run": str(tmp_path)})
    make_certificates(tmp_path, config.hosts.hosts, [n.name for n in config.nodes] + [MONITOR])
    hosts = HostsConfig(config.hosts.hosts, config.hosts.port, config.hosts.lease_s, str(tmp_path))
    clients = {n.name: Access.from_mapping(n.access, n.name) for n in config.nodes_of("perception")}
    settings = hosts.router_settings("perception", clients)
    acl = settings["access_control"]
    assert acl["default_permission"] == "deny" and all(r["permission"] == "allow" for r in acl["rules"])
    assert {s["id"] for s in acl["subjects"]} == {"router:lidar", "router:logging", "client:tracker", "client:monitor"}
    assert settings["connect/endpoints"] == ["tls/10.231.0.1:7447"]  # the host before it; logging connects to it
    tracker = rules_of(acl, "client:tracker")
    assert allowed(tracker, "put", "ingress") == {
        "mot/*/tracks",
        "mot/*/source/tracker",
        "mot/*/eos/tracker",
        "mot/@health/tracker",
        "mot/@state/tracker/*",  # its snapshots (nodes/tracker/snapshot.py)
    }
    assert "mot/*/detections/*" in allowed(tracker, "declare_subscriber", "ingress")
    assert allowed(tracker, "declare_queryable", "ingress") == {  # its control, its caches, its health's
        "mot/@control/tracker",
        "mot/@cache/tracker/**",
        "mot/@health/tracker",
        "mot/@health/tracker/@adv/**",
    }
    cache = {"mot/@health/tracker", "mot/@health/tracker/@adv/**"}  # zenoh.ext's cache announces itself
    assert allowed(tracker, "liveliness_token", "ingress") == {"mot/@alive/tracker"} | cache
    monitor = rules_of(acl, "client:monitor")
    assert allowed(monitor, "put", "ingress") == set() and allowed(monitor, "declare_queryable", "ingress") == set()
    assert settings["transport/link/tls/enable_mtls"] is True
    assert settings["transport/link/tls/listen_certificate"].endswith("perception.pem")


def test_certificates_carry_the_names_the_access_control_matches(tmp_path):
    make_certificates(tmp_path, {"perception": "10.231.0.2"}, ["tracker"])
    host = x509.load_pem_x509_certificate((tmp_path / "perception.pem").read_bytes())
    node = x509.load_pem_x509_certificate((tmp_path / "tracker.pem").read_bytes())
    ca = x509.load_pem_x509_certificate((tmp_path / "ca.pem").read_bytes())
    cn = x509.oid.NameOID.COMMON_NAME
    assert host.subject.get_attributes_for_oid(cn)[0].value == "perception"
    assert node.subject.get_attributes_for_oid(cn)[0].value == "tracker"
    san = host.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert [str(ip) for ip in san.get_values_for_type(x509.IPAddress)] == ["10.231.0.2"]
    assert host.issuer == ca.subject and node.issuer == ca.subject
    node.verify_directly_issued_by(ca)
    assert (tmp_path / "tracker.key").stat().st_mode & 0o077 == 0  # keys readable by the owner only


@pytest.mark.parametrize(
    "raw, message",
    [
        ({"hosts": {"a": "not-an-ip"}}, "hosts.a: 'not-an-ip' is not an IP address"),
        ({"security": {"certs": "x"}}, "'security' needs 'hosts'"),
        ({"hosts": {"a": "10.0.0.1"}, "lease_s": 0}, "'lease_s' must be positive"),
        ({"hosts": {"a": "10.0.0.1"}, "security": {"ca": "x"}}, "'security' is a mapping with 'certs'"),
    ],
)
def test_bad_hosts_entries_name_the_problem(raw, message):
    with pytest.raises(ValueError, match=message):
        HostsConfig.parse(raw, "launch file")
