"""A remote operator on a shaped link: 20 Mbit/s each way, 50 ms round trip (bench/bench_remote_link.py
--quick, in its own network namespace): with the default config, a 3D view and a console's teleop
socket at once. The live view keeps ≥ 10 Hz within its budget, commands keep their round trip
while the scene loads and after, the scene arrives within seconds."""

from __future__ import annotations

import json
import pathlib
import shutil
import subprocess
import sys

import pytest

from conftest import require

REPO = pathlib.Path(__file__).resolve().parent.parent
pytestmark = pytest.mark.timeout(240)


def namespaces_work() -> bool:
    if not (shutil.which("unshare") and shutil.which("tc")):
        return False
    probe = subprocess.run(["unshare", "-rn", "tc", "qdisc", "show", "dev", "lo"], capture_output=True)
    return probe.returncode == 0


def test_the_default_config_over_a_20_mbit_50_ms_link(tmp_path) -> None:
    require("unshare -rn and tc", namespaces_work(), "apt-get install iproute2 util-linux (make system-packages); "
            "user namespaces must be allowed")
    out = tmp_path / "remote_link.json"
    run = subprocess.run([sys.executable, str(REPO / "bench" / "bench_remote_link.py"), "--quick", "--seconds", "15",
                          "--out", str(out)], capture_output=True, text=True, timeout=200)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    case = json.loads(out.read_text())["cases"][0]
    assert case["link"] == "shaped" and case["gaussians"] == 200_000
    assert case["first_scene_s"] is not None and case["first_scene_s"] < 10.0, case
    assert case["cloud_hz"] >= 10.0, case
    assert case["view_mbps"] <= case["max_mbps"] * 1.15, case  # the budget holds (viser framing aside)
    assert case["points_per_frame_mean"] > 5_000, case  # a readable near field, not a trickle
    # The target, over the whole run: the scene loading too. The view's connection is paced
    # below the link (server.pacing), so neither the scene nor a cloud queues ahead of the acks.
    assert case["rtt_p50_ms"] < 100 and case["rtt_p99_ms_whole_run"] < 150, case
