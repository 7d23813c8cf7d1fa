"""The `rf` command: one entry point, one sub-command module per subsystem."""

from __future__ import annotations

import argparse
import logging
import sys

from rf.record import cli as record_cli
from rf.render import cli as render_cli
from rf.scene import cli as scene_cli
from rf.sim import cli as sim_cli
from rf.study import cli as study_cli
from server import cli as server_cli


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rf", description="Reality Fusion: 3DGS + live RGB-D teleoperation.")
    parser.add_argument("-v", "--verbose", action="store_true", help="log at DEBUG level")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in (scene_cli, sim_cli, render_cli, record_cli, study_cli, server_cli):
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
