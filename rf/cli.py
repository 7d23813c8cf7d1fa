"""The `rf` command: one entry point, one sub-command module per subsystem.

Exit codes: 0 done, 2 a user error (bad argument, file or config; a port in use), printed as one
line on stderr naming the problem.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import pathlib
import sys

from rf import config_cli, logs
from rf.record import cli as record_cli
from rf.render import cli as render_cli
from rf.scene import cli as scene_cli
from rf.sim import cli as sim_cli
from rf.study import cli as study_cli
from server import cli as server_cli


def _add_logging_options(parser: argparse.ArgumentParser) -> None:
    # SUPPRESS: an option given before the sub-command is not reset by the sub-parser's default.
    parser.add_argument("-v", "--verbose", dest="log_level", action="store_const", const="DEBUG",
                        default=argparse.SUPPRESS, help="log at DEBUG level (= --log-level DEBUG)")  # fmt: skip
    parser.add_argument("--log-level", type=str.upper, choices=logs.LEVELS, default=argparse.SUPPRESS,
                        help="least severe level logged (default INFO)")  # fmt: skip
    parser.add_argument("--log-json", type=pathlib.Path, default=argparse.SUPPRESS, metavar="FILE",
                        help="also append every log record (audit records included) to FILE as JSON lines")  # fmt: skip


def _sub_parsers(parser: argparse.ArgumentParser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in action.choices.values():
                yield child
                yield from _sub_parsers(child)


def version() -> str:
    try:
        return importlib.metadata.version("reality-fusion")
    except importlib.metadata.PackageNotFoundError:  # run from a checkout that was never installed
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rf", description="Reality Fusion: 3DGS + live RGB-D teleoperation.")
    parser.add_argument("--version", action="version", version=f"rf (reality-fusion) {version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    parser.set_defaults(func=lambda args: (parser.print_help(), 2)[1])  # `rf` alone: the commands, not an error
    for module in (scene_cli, sim_cli, render_cli, record_cli, study_cli, server_cli, config_cli):
        module.register(sub)
    for p in (parser, *_sub_parsers(parser)):  # `rf -v serve` and `rf serve -v` alike
        _add_logging_options(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        logs.configure(getattr(args, "log_level", "INFO"), getattr(args, "log_json", None))
    except OSError as exc:
        print(f"rf: cannot open the JSON log {args.log_json}: {exc.strerror}", file=sys.stderr)
        return 2
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
