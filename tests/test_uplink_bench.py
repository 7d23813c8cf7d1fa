"""The robot → server uplink on a shaped link (bench/bench_uplink.py --quick, in its own network
namespace: 20 Mbit/s each way, 20 ms round trip, the rosbridge peer publishing real Redwood frames
at HD720 30 Hz). Loose bounds, ratios between the two cases of one run, not absolute timings:
raw HD720 does not fit (back-pressure throttles it to what the link carries), the shipped config
(640x360 compressedDepth PNG + JPEG, 15 Hz) fits with several times the fused rate and fresh frames."""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys

import pytest

from conftest import require
from test_remote_link import namespaces_work

REPO = pathlib.Path(__file__).resolve().parent.parent
pytestmark = pytest.mark.timeout(600)


def test_the_shipped_robot_config_fits_a_20_mbit_uplink(tmp_path, fixtures_dir) -> None:
    require("unshare -rn and tc", namespaces_work(), "apt-get install iproute2 util-linux (make system-packages); "
            "user namespaces must be allowed")
    out = tmp_path / "uplink.json"
    run = subprocess.run([sys.executable, str(REPO / "bench" / "bench_uplink.py"), "--quick", "--seconds", "10",
                          "--out", str(out)], capture_output=True, text=True, timeout=580,
                         env={**__import__("os").environ, "RF_FIXTURES": str(fixtures_dir)})
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    result = json.loads(out.read_text())
    raw, shipped = (next(c for c in result["cases"] if c["case"].startswith(p)) for p in ("raw HD720", "PNG 640x360, shipped"))
    assert raw["point_error"]["exact"] and raw["point_error"]["chamfer_p95_mm"] == 0.0  # raw is the reference
    assert 0 < shipped["point_error"]["chamfer_p95_mm"] < 10.0  # a quarter of the pixels, within a voxel
    assert shipped["transport"] == "compressedDepth png (16UC1) + jpeg colour"
    assert raw["transport"] == "raw 16UC1 + jpeg colour"
    # The link is full either way (the shaping holds), but only the shipped stream fits it:
    assert shipped["uplink_mbps"] < 20.5 and raw["uplink_mbps"] < 20.5
    assert shipped["fused_hz"] > 2 * raw["fused_hz"], (shipped, raw)  # ~13x on a quieter machine
    assert shipped["frame_age_p50_ms"] < raw["frame_age_p50_ms"] / 4, (shipped, raw)
    # Back-pressure: raw frames queue, so the throttle went up to about what the link carries (≥ 0.5 s).
    assert raw["throttle_ms_at_end"] >= 500 and raw["configured_throttle_ms"] == 0, raw
    assert result["voxel_fill"]["640x360_fills_of_hd720"] > 0.5
