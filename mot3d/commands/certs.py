"""`mot3d certs --launch FILE --out DIR`: a development CA and the certificates of a launch file's
hosts and nodes (mot3d/certs.py), for its `security` block."""

from __future__ import annotations


def add_parser(sub) -> None:
    p = sub.add_parser(
        "certs",
        help="make a development CA and one certificate per host and node of a launch file",
        description="Write DIR/ca.pem (+ ca.key) and, per host and per node of the launch file (and for the monitor), "
        "DIR/<name>.pem + DIR/<name>.key signed by it: the common name is the name the generated access control "
        "matches; a host's certificate also holds its address. For development: sign with your own CA in the field.",
    )
    p.add_argument("--launch", required=True, help="launch file with 'hosts' (and 'security')")
    p.add_argument("--out", required=True, help="certificates folder (the launch file's security.certs)")
    p.add_argument("--names", default="", help="comma-separated extra client names to certify")
    p.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="a parameter of the launch file (its `params`)",
    )
    p.set_defaults(func=run)


def run(args) -> int:
    from pathlib import Path

    from mot3d.certs import make_certificates
    from mot3d.commands.launch import parse_params
    from mot3d.node_settings import settings_of
    from pipeline.errors import InputError
    from pipeline.launcher import load_launch_file
    from pipeline.roles import MONITOR, names

    config = load_launch_file(args.launch, settings_of, parse_params(args.param))
    if not config.hosts.hosts:
        raise InputError("the launch file names no hosts ('hosts: {name: address}')", args.launch)
    clients = [n.name for n in config.nodes] + [MONITOR] + names(args.names)
    written = make_certificates(Path(args.out), config.hosts.hosts, list(dict.fromkeys(clients)))
    print(f"mot3d certs: CA and {len(written) - 1} certificate(s) in {args.out}: {', '.join(p.stem for p in written)}")
    return 0
