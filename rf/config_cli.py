"""`rf config list | copy NAME DEST`: the shipped configs, to start your own robot's from."""

from __future__ import annotations

import argparse
import pathlib
import sys

from rf import config_files


def register(sub: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    """Add `rf config ...` to the `rf` parser."""
    p = sub.add_parser("config", help="list the shipped configs or copy one out to edit")
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])
    cmds = p.add_subparsers(dest="config_command", metavar="CONFIG_COMMAND")
    cmds.add_parser("list", help="the shipped configs and where they are installed").set_defaults(func=_list)
    c = cmds.add_parser("copy", help="copy a shipped config (e.g. turtlebot3_rosbridge.yaml) to DEST")
    c.add_argument("name", help="one of `rf config list`")
    c.add_argument("dest", type=pathlib.Path, help="file to write (refuses to overwrite)")
    c.set_defaults(func=_copy)


def _list(args: argparse.Namespace) -> int:
    for name in config_files.names():
        print(config_files.packaged(name))
    return 0


def _copy(args: argparse.Namespace) -> int:
    try:
        source = config_files.packaged(args.name)
    except KeyError as exc:
        print(f"rf config: {exc.args[0]}", file=sys.stderr)
        return 2
    dest = args.dest / args.name if args.dest.is_dir() else args.dest
    try:
        with open(dest, "x", encoding="utf-8") as f:  # "x": never overwrite someone's edited config
            f.write(source.read_text(encoding="utf-8"))
    except OSError as exc:
        print(f"rf config: cannot write {dest}: {exc.strerror}", file=sys.stderr)
        return 2
    print(f"wrote {dest}")
    return 0
