"""`rf record info FILE` and `rf record export FILE --csv [--out DIR]`."""

from __future__ import annotations

import argparse
import datetime
import pathlib
import sys


def info(args: argparse.Namespace) -> int:
    from rf.record.reader import Recording, RecordingError

    try:
        summary = Recording(args.file).info()
    except RecordingError as exc:
        print(f"rf record info: {exc}", file=sys.stderr)
        return 2
    start = datetime.datetime.fromtimestamp(summary.start_s, datetime.timezone.utc).isoformat() if summary.start_s else "-"
    print(f"file:     {summary.path}")
    print(f"complete: {'yes' if summary.complete else 'no (cut short: read up to its last chunk)'}")
    print(f"start:    {start}")
    print(f"duration: {summary.duration_s:.2f} s")
    for key, value in sorted(summary.metadata.items()):
        print(f"meta:     {key} = {value}")
    print(f"channels: {len(summary.channels)}")
    width = max((len(c.topic) for c in summary.channels), default=5)
    for c in summary.channels:
        print(f"  {c.topic:<{width}}  {c.count:>7}  {c.schema}")
    print(f"events:   {len(summary.events)}")
    for stamp_s, kind, message in summary.events:
        offset = stamp_s - (summary.start_s or stamp_s)
        print(f"  {offset:8.2f} s  {kind:<15} {message}")
    return 0


def export(args: argparse.Namespace) -> int:
    from rf.record.export import export_csv
    from rf.record.reader import Recording, RecordingError

    if not args.csv:
        print("rf record export: choose a format (--csv)", file=sys.stderr)
        return 2
    try:
        recording = Recording(args.file)
    except RecordingError as exc:
        print(f"rf record export: {exc}", file=sys.stderr)
        return 2
    out_dir = pathlib.Path(args.out) if args.out else recording.path.parent
    for path in export_csv(recording, out_dir):
        print(path)
    return 0


def register(sub: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    """Add `rf record` to the `rf` parser."""
    p = sub.add_parser("record", help="inspect and export session recordings (MCAP)")
    rsub = p.add_subparsers(dest="record_command", required=True, metavar="ACTION")
    i = rsub.add_parser("info", help="channels, counts, duration and events of a recording")
    i.add_argument("file")
    i.set_defaults(func=info)
    e = rsub.add_parser("export", help="write a recording's events and trajectory as CSV")
    e.add_argument("file")
    e.add_argument("--csv", action="store_true", help="CSV files: <name>_events.csv and <name>_trajectory.csv")
    e.add_argument("--out", default=None, help="folder for the files (default: the recording's)")
    e.set_defaults(func=export)
