"""docs/ARCHITECTURE.md stays true: every path it names in backticks exists in the repository.

A path with a slash is taken from the repository root (a folder the build makes, like web/xr/dist/,
counts when git ignores it as build output); a bare file name (`pipeline.py`) is looked up in the
folder its table row is about (the row's first cell), or outside a table anywhere under rf/,
server/ and web/.
"""

from __future__ import annotations

import re
import subprocess

from conftest import REPO

DOC = REPO / "docs" / "ARCHITECTURE.md"
PATHLIKE = re.compile(r"^\w[\w./-]*(/|\.(py|yaml|js|html|json|md))$")  # not a URL path like /static/


def named_paths() -> list[tuple[str, str | None]]:
    """(path as written, the folder of its table row or None)."""
    found = []
    for line in DOC.read_text(encoding="utf-8").splitlines():
        row = re.match(r"^\| `([\w./-]+/)`", line)
        for token in re.findall(r"`([^`\s]+)`", line):
            if PATHLIKE.match(token):
                found.append((token, row.group(1) if row else None))
    return found


def exists(path: str, folder: str | None) -> bool:
    if "/" in path.rstrip("/") or path == folder:  # a path from the root (or the row's own folder)
        if (REPO / path).exists():
            return True
        return subprocess.run(["git", "check-ignore", "-q", path], cwd=REPO).returncode == 0  # build output
    if folder:
        return (REPO / folder / path).exists()
    return any(any((REPO / top).rglob(path)) for top in ("rf", "server", "web")) or (REPO / path).exists()


def test_every_path_the_architecture_doc_names_exists() -> None:
    paths = named_paths()
    assert len(paths) > 40  # the doc names its rooms, threads and entry points
    missing = [p for p, folder in paths if not exists(p, folder)]
    assert not missing, f"docs/ARCHITECTURE.md names paths that do not exist: {missing}"


def test_a_stale_path_is_caught(tmp_path, monkeypatch) -> None:
    import test_architecture_doc as doc

    fake = tmp_path / "ARCHITECTURE.md"
    fake.write_text("| `rf/fusion/` | `pipeline.py`, `voxel.py` |\n- `rf/scene/` needs `server/nowhere.py`\n")
    monkeypatch.setattr(doc, "DOC", fake)
    assert [p for p, f in doc.named_paths() if not doc.exists(p, f)] == ["voxel.py", "server/nowhere.py"]


def test_the_readme_s_figures_are_the_code_s() -> None:
    """Figures a new user found stale: the keepalive (the config's defaults) and the watchdog."""
    from rf.config import ServerConfig
    from rf.robot.config import TeleopConfig

    readme = (REPO / "README.md").read_text(encoding="utf-8")
    server = ServerConfig()
    assert f"`ws_ping_timeout_s`, {server.ws_ping_interval_s:g} + {server.ws_ping_timeout_s:g} s," in readme
    assert f"the input is stale ({TeleopConfig().watchdog_s * 1000:g} ms)" in readme
    assert "ZED wrapper 5.x" not in readme  # the 5.x topic and frame names arrived in 5.1
