"""Sub-commands of `rf` for this subsystem (filled in by its issue)."""

import argparse


def register(sub: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    """Add this subsystem's sub-commands to the `rf` parser."""
