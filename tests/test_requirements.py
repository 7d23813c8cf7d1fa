"""The dependency ranges pyproject.toml gives pip are pairs known to work together.

torch wheels before 2.3 were built against numpy 1.x: with numpy 2 installed beside them, the
renderer's torch.from_numpy fails ("A module that was compiled using NumPy 1.x cannot be run in
NumPy 2"). pip resolves each range on its own, so a numpy range that admits 2.x needs a torch floor
of 2.3 or later; a lower torch floor needs numpy capped below 2.
"""

from __future__ import annotations

import re

from packaging.requirements import Requirement
from packaging.version import Version

from conftest import REPO

FIRST_TORCH_FOR_NUMPY_2 = Version("2.3.0")


def requirements() -> dict[str, Requirement]:
    """pyproject.toml's `dependencies` (read as text: tomllib is newer than the oldest Python supported)."""
    text = (REPO / "pyproject.toml").read_text(encoding="utf-8")
    block = re.search(r"^dependencies = \[(.*?)^\]", text, re.M | re.S).group(1)
    return {(r := Requirement(line)).name: r for line in re.findall(r'^\s*"([^"]+)"', block, re.M)}


def admits(requirement: Requirement, version: str) -> bool:
    return requirement.specifier.contains(Version(version), prereleases=False)


def test_no_torch_pip_may_pick_meets_a_numpy_2_it_was_not_built_for() -> None:
    deps = requirements()
    torch, numpy = deps["torch"], deps["numpy"]
    lowest_torch_allowed = [v for v in ("2.0.1", "2.1.2", "2.2.2", "2.3.0", "2.3.1") if admits(torch, v)]
    assert lowest_torch_allowed, torch
    if admits(numpy, "2.0.0"):
        assert Version(lowest_torch_allowed[0]) >= FIRST_TORCH_FOR_NUMPY_2, (torch, numpy)


def test_the_pinned_torch_is_inside_the_range() -> None:
    pins = [line.split("==") for line in (REPO / "constraints.txt").read_text().splitlines() if "==" in line]
    assert admits(requirements()["torch"], dict(pins)["torch"])
