"""`mot3d record --info FILE`: what a recording holds — channels, message counts, duration, and per
publisher whether its sequence numbers are complete. Reads truncated files (a killed recorder)
up to their last complete chunk. (The recorder itself is the node `mot3d node recorder`.)"""

from __future__ import annotations

import json
import sys


def add_parser(sub) -> None:
    p = sub.add_parser("record", help="inspect an MCAP recording (mot3d record --info FILE)")
    p.add_argument("--info", required=True, metavar="FILE", help="recording to summarise")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    from pipeline.mcap_io import summarize

    summary = summarize(args.info)
    if args.json:
        print(json.dumps(summary.to_json(), indent=2))
    else:
        print_summary(summary)
    return 0


def print_summary(summary) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console(highlight=False, width=None if sys.stdout.isatty() else 160)
    state = (
        "truncated (no footer: the recorder did not finish; read up to the last complete chunk)"
        if summary.truncated
        else "complete"
    )
    console.print(f"{summary.path}: {state}")
    console.print(
        f"{summary.messages} messages, {summary.bytes / 1e6:.2f} MB, {summary.duration_s:.3f} s, "
        f"{len(summary.channels)} channels"
    )
    channels = Table("channel", "schema", "messages", "MB", title="channels", title_justify="left")
    for c in sorted(summary.channels.values(), key=lambda c: c.topic):
        channels.add_row(c.topic, c.schema_name or "-", str(c.messages), f"{c.bytes / 1e6:.3f}")
    console.print(channels)
    publishers = Table(
        "channel",
        "source",
        "messages",
        "seq",
        "missing",
        "duplicates",
        "resets",
        title="publishers",
        title_justify="left",
    )
    for (topic, source), p in sorted(summary.publishers.items()):
        style = None if p.complete else "red"
        publishers.add_row(
            topic,
            source,
            str(p.messages),
            f"{p.first_seq}..{p.last_seq}",
            str(p.missing),
            str(p.duplicates),
            str(p.resets),
            style=style,
        )
    console.print(publishers)
    if summary.unreadable_headers:
        console.print(f"[red]{summary.unreadable_headers} message(s) without a readable header[/red]")
