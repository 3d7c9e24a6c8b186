"""`mot3d record --info FILE`: what a recording holds — channels, message counts, duration, and per
publisher whether its sequence numbers are complete. Reads truncated files (a killed recorder)
up to their last complete chunk. (The recorder itself is the node `mot3d node recorder`.)

`mot3d record --export-foxglove IN.mcap OUT.mcap`: the recording converted to Foxglove-native
messages, the channels of the live viewer (pipeline/foxglove_scene.py), each message with its
original receive time; open OUT.mcap in Foxglove."""

from __future__ import annotations

import json
import sys


def add_parser(sub) -> None:
    p = sub.add_parser(
        "record",
        help="inspect an MCAP recording (--info FILE) or convert it for Foxglove (--export-foxglove IN OUT)",
    )
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--info", metavar="FILE", help="recording to summarise")
    what.add_argument(
        "--export-foxglove",
        nargs=2,
        metavar=("IN", "OUT"),
        help="write the recording IN as a Foxglove-native MCAP file OUT (the live viewer's channels)",
    )
    p.add_argument("--json", action="store_true", help="with --info: print the summary as JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    from pipeline.mcap_io import summarize

    if args.export_foxglove:
        if args.json:
            from pipeline.errors import InputError

            raise InputError("--json goes with --info")
        return export_foxglove(*args.export_foxglove)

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


def export_foxglove(source: str, target: str) -> int:
    from pipeline.foxglove_scene import export_recording

    export = export_recording(source, target)
    print(f"mot3d record: {export.describe()}")
    for topic in export.topics:
        print(f"  {topic}")
    return 0
