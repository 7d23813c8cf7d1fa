"""Files that hold secrets or people's data are owner-only (0600) whatever the umask or what was
there before; the study's CSV is safe to open in a spreadsheet; recording names are real names."""

from __future__ import annotations

import csv
import os
import pathlib
import stat

import pytest

from rf.record.sinks import McapSink
from rf.study.results import TrialResult, append_row, neutralise_cell
from server.routes.recording import RecordingStartRequest
from server.tls import KEY_NAME, ensure_self_signed
from support import local_test_client
from test_teleop_ws import app_of  # noqa: F401 (fixture)


def mode_of(path: pathlib.Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


@pytest.fixture
def permissive_umask():
    """umask 0: a file created without an explicit mode would be world-readable (0666)."""
    old = os.umask(0)
    yield
    os.umask(old)


# ------------------------------------------------------------------------------------------ TLS key
def test_a_regenerated_tls_key_over_a_world_readable_file_is_0600(tmp_path, permissive_umask) -> None:
    key_path = tmp_path / KEY_NAME
    key_path.write_text("an old key")
    key_path.chmod(0o644)
    cert, key = ensure_self_signed("127.0.0.1", tmp_path)  # no certificate yet: a new pair
    assert key == key_path and mode_of(key) == 0o600
    assert key.read_text().startswith("-----BEGIN PRIVATE KEY-----")
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".rf-key-")]  # no staged file left


def test_a_new_tls_key_is_0600(tmp_path, permissive_umask) -> None:
    _, key = ensure_self_signed("127.0.0.1", tmp_path / "new")
    assert mode_of(key) == 0o600


# ----------------------------------------------------------------------------- recordings, results
def test_a_recording_is_0600_whatever_the_umask(tmp_path, permissive_umask) -> None:
    sink = McapSink(tmp_path / "rec" / "session.mcap", 1 << 20, {"link": "sim"})
    sink.close()
    assert mode_of(tmp_path / "rec" / "session.mcap") == 0o600
    with pytest.raises(FileExistsError):  # still never overwrites a recording
        McapSink(tmp_path / "rec" / "session.mcap", 1 << 20)


def result(**overrides) -> TrialResult:
    base = dict(participant="P01", trial_id="P01-1", order_index=1, condition="hybrid", route="A", status="completed",
                start_time_utc="2026-12-18T10:00:00Z", end_time_utc="2026-12-18T10:02:00Z", task_time_s=100.0,
                splits_s=[50.0, 50.0], collisions=0, estops=0, path_length_m=3.2, mean_speed_mps=0.03,
                max_speed_mps=0.05, recording="P01-1.mcap")
    return TrialResult(**{**base, **overrides})


def test_results_csv_is_0600_and_a_world_readable_one_is_narrowed(tmp_path, permissive_umask) -> None:
    path = tmp_path / "results" / "results.csv"
    append_row(path, result(), goals=2)
    assert mode_of(path) == 0o600
    path.chmod(0o644)  # written by an older version
    append_row(path, result(trial_id="P01-2"), goals=2)
    assert mode_of(path) == 0o600
    assert len(list(csv.DictReader(path.open()))) == 2


HOSTILE = [
    "=cmd|' /C calc'!A0", "+HYPERLINK(\"http://evil.example\")", "-2+3", "@SUM(1+1)",
    "ok\r\nP99,fake-row,1,x", "\x1b[2J\x1b[31mred", "tab\tinside", "\x00nul", "\x85next-line",
]


@pytest.mark.parametrize("text", HOSTILE)
def test_csv_cells_from_outside_cannot_be_formulas_rows_or_escapes(tmp_path, text: str) -> None:
    path = tmp_path / "results.csv"
    append_row(path, result(abort_reason=text, condition=text, status="aborted"), goals=2)
    raw = path.read_text()
    rows = list(csv.DictReader(path.open(newline="")))
    assert len(rows) == 1 and raw.count("\n") == 2, raw  # header and one row: no faked row
    for column in ("abort_reason", "condition"):
        cell = rows[0][column]
        assert not cell.startswith(("=", "+", "-", "@")), cell
        assert not any(ord(c) < 0x20 or 0x7f <= ord(c) <= 0x9f for c in cell), repr(cell)
    assert rows[0]["participant"] == "P01" and rows[0]["task_time_s"] == "100.0000"  # the rest as before


def test_neutralise_cell_quotes_formulas_and_escapes_control_characters() -> None:
    assert neutralise_cell("plain text, 3 goals") == "plain text, 3 goals"
    for start in "=+-@":
        assert neutralise_cell(start + "1") == "'" + start + "1"
    assert neutralise_cell("a\r\nb\tc\x1b[0m") == "a\\r\\nb\\tc\\x1b[0m"
    assert neutralise_cell("\r=1") == "\\r=1"  # escaped first: no longer a formula either
    assert neutralise_cell("a=1") == "a=1"


# ---------------------------------------------------------------------------------- recording names
@pytest.mark.parametrize("name", [".", "..", ".hidden", "a/b", "../up", "a\\b", "/abs", "", "x" * 101, "a b"])
def test_recording_names_that_are_not_real_names_are_422(app_of, name: str) -> None:  # noqa: F811
    app, runtime, link = app_of()
    with local_test_client(app) as client:
        r = client.post("/api/v1/recording/start", json={"name": name})
    assert r.status_code == 422, (name, r.text)
    assert r.json()["detail"].startswith("name:")


@pytest.mark.parametrize("name", ["trial-1", "P01_route.A", "session-20261218", "a..b", "x" * 100])
def test_real_recording_names_are_accepted(name: str) -> None:
    assert RecordingStartRequest(name=name).name == name
