"""Zenoh configuration for a bus that only lets in who belongs: mutual TLS and access control.

Certificates (`mot3d certs` makes a development set): `<dir>/ca.pem`, and per host and per node
`<dir>/<name>.pem` + `<dir>/<name>.key`, the common name being the host or node name.

Mutual TLS. A host's router listens on `tls/<address>:<port>` with its host certificate (whose
subject alternative names hold the address: a client checks it) and connects to the other
routers with the same certificate; its nodes connect to it with their own. Both sides require a
certificate signed by the CA (`enable_mtls` on both: zenoh's client does not present one
otherwise); plain TCP, another CA, no certificate or a name not in the server's SAN is refused.

Access control (`access_control`), generated per router from the launch file: default deny, and
allow lists only (with default allow, overlapping subjects let any allow win, so a deny could
never be relied on). Rules see the connection, not the node behind a router, so each router
enforces the rules of its own clients and trusts the other routers (which enforce theirs). A
client is identified by its certificate's common name. Its rules come from its `Access`
(`pipeline/roles.py`): `put` only on what it publishes; `declare_subscriber` on what it reads and
the `put`s there delivered to it; its queryables and the queries they are sent; its liveliness
token; the liveliness of others; and for latest-value keys the query / reply / queryable /
liveliness traffic of zenoh.ext's cache on the key and under `<key>/@adv/**`. A denied `put`
returns normally and is dropped silently: the nodes' health (`expected_input_missing`) and the
monitor make missing input visible instead.
"""

from __future__ import annotations

from pathlib import Path

from pipeline.roles import LATEST_FAMILIES, Access

CA_NAME = "ca"
ALL_MESSAGES = (
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
)
# every mot3d key family: `**` never matches a chunk starting with `@`, so each is named
ALL_KEYS = (
    "mot/**",
    "mot/@alive/**",
    "mot/@health/**",
    "mot/@health/**/@adv/**",
    "mot/@metrics/**",
    "mot/@metrics/**/@adv/**",
    "mot/@control/**",
    "mot/@flush/**",
    "mot/@hosts/**",
)


def certificate_paths(directory: str | Path, name: str) -> tuple[Path, Path]:
    """(certificate, private key) of `name` in a certificates folder."""
    directory = Path(directory)
    return directory / f"{name}.pem", directory / f"{name}.key"


def tls_settings(directory: str | Path, name: str, listen: bool) -> dict[str, object]:
    """Config entries (key path -> value) for mutual TLS as `name`: a client presents its
    certificate when connecting; a router (`listen`) also listens with it."""
    cert, key = certificate_paths(directory, name)
    ca, _ = certificate_paths(directory, CA_NAME)
    for path in (cert, key, ca):
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such certificate file (make them with `mot3d certs`)")
    out: dict[str, object] = {
        "transport/link/tls/root_ca_certificate": str(ca),
        "transport/link/tls/enable_mtls": True,
        "transport/link/tls/connect_certificate": str(cert),
        "transport/link/tls/connect_private_key": str(key),
    }
    if listen:
        out["transport/link/tls/listen_certificate"] = str(cert)
        out["transport/link/tls/listen_private_key"] = str(key)
    return out


def access_control(clients: dict[str, Access], routers: list[str]) -> dict:
    """The `access_control` section of a router: each client (certificate common name -> its
    Access) gets exactly its keys, the other routers everything; anything else is denied."""
    rules, subjects, policies = [], [], []
    for name in routers:
        subject = f"router:{name}"
        subjects.append({"id": subject, "cert_common_names": [name]})
        rule = f"{subject}:all"
        rules.append(_rule(rule, ALL_MESSAGES, ("ingress", "egress"), ALL_KEYS))
        policies.append({"id": f"{subject}:policy", "rules": [rule], "subjects": [subject]})
    for name, access in clients.items():
        subject = f"client:{name}"
        subjects.append({"id": subject, "cert_common_names": [name]})
        own = [r for r in client_rules(subject, access) if r["key_exprs"]]
        rules += own
        policies.append({"id": f"{subject}:policy", "rules": [r["id"] for r in own], "subjects": [subject]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def client_rules(subject: str, a: Access) -> list[dict]:
    cache = tuple(k for key in a.latest for k in (key, f"{key}/@adv/**"))
    history = tuple(k for key in a.reads_latest for k in (key, f"{key}/@adv/**"))
    # a cache is asked with the late joiner's key expression, which a rule must include
    asked = tuple(k for key in LATEST_FAMILIES for k in (key, f"{key}/@adv/**")) if a.latest else ()
    return [
        _rule(f"{subject}:publish", ("put", "delete"), ("ingress",), a.publishes),
        # a publisher is told of the subscriptions matching its keys (zenoh drops puts nobody reads), which
        # may be broader than its keys (the recorder's mot/**): any subscription may be announced to it
        _rule(f"{subject}:readers", ("declare_subscriber",), ("egress",), ALL_KEYS if a.publishes else ()),
        _rule(f"{subject}:subscribe", ("declare_subscriber",), ("ingress",), a.subscribes),
        _rule(f"{subject}:delivered", ("put", "delete"), ("egress",), a.subscribes),
        _rule(f"{subject}:queryable", ("declare_queryable", "reply"), ("ingress",), a.queryables),
        _rule(f"{subject}:asked", ("query",), ("egress",), a.queryables),
        _rule(f"{subject}:query", ("query",), ("ingress",), a.queries),
        _rule(f"{subject}:answerers", ("declare_queryable",), ("egress",), ALL_KEYS if a.queries else ()),
        _rule(f"{subject}:answered", ("reply",), ("egress",), a.queries),
        _rule(f"{subject}:token", ("liveliness_token",), ("ingress",), a.liveliness),
        _rule(
            f"{subject}:watch",
            ("declare_liveliness_subscriber", "liveliness_query"),
            ("ingress",),
            a.watches,
        ),
        _rule(f"{subject}:watched", ("liveliness_token", "reply"), ("egress",), a.watches),
        # zenoh.ext's cache of its latest-value keys: it announces itself and answers queries
        _rule(f"{subject}:cache", ("declare_queryable", "reply", "liveliness_token"), ("ingress",), cache),
        _rule(f"{subject}:cache-asked", ("query",), ("egress",), cache + asked),
        # a late joiner: finds the caches and queries them
        _rule(
            f"{subject}:history", ("query", "liveliness_query", "declare_liveliness_subscriber"), ("ingress",), history
        ),
        _rule(f"{subject}:history-answered", ("reply", "liveliness_token"), ("egress",), history),
    ]


def _rule(rule_id: str, messages, flows, keys) -> dict:
    return {
        "id": rule_id,
        "permission": "allow",
        "flows": list(flows),
        "messages": list(messages),
        "key_exprs": list(keys),
    }
