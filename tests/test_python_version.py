"""The oldest Python the package claims (`requires-python`) can run every module.

No Python 3.10 interpreter is reachable from this machine's registries (Debian 12 ships 3.11 only;
`uv python install` fetches from GitHub), so the check is static: vermin reads every module and
names any syntax, module, function or keyword argument newer than the claimed version.
Annotations are evaluated (`--eval-annotations`) because pydantic evaluates them at run time.
"""

from __future__ import annotations

import importlib.metadata
import re
import subprocess
import pathlib
import sysconfig

from conftest import REPO


def test_every_module_runs_on_the_oldest_claimed_python() -> None:
    claimed = importlib.metadata.metadata("reality-fusion")["Requires-Python"]
    oldest = re.fullmatch(r">=\s*(3\.\d+)", claimed.strip())
    assert oldest, f"requires-python {claimed!r} is not a plain '>=3.N'"
    assert oldest.group(1) == "3.10", "Ubuntu 22.04 (ROS 2 Humble, the TurtleBot3 SBC image) runs 3.10"
    result = subprocess.run(
        [str(pathlib.Path(sysconfig.get_path("scripts")) / "vermin"), f"--target={oldest.group(1)}-", "--violations", "--no-tips",
         "--eval-annotations", "-q", "rf", "server", "tests", "bench"],
        cwd=REPO, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert result.returncode == 0, f"newer than Python {oldest.group(1)}:\n{result.stdout}{result.stderr}"
