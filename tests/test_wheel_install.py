"""A wheel built from the checkout's files installs outside it and serves the console (issue 14).

The wheel is built from a copy of what a clean clone holds (git's tracked and not-ignored files),
installed with `--no-deps` into a fresh venv in a temporary folder, and run from there: `rf serve`
with no `--config` (the shipped simulated maze), then the console page, its script and the API are
fetched over HTTP. The venv borrows the dependencies already installed in this one through a
`.pth` path line (reinstalling torch would take minutes); that line adds folders to `sys.path`
without running the editable install's import hook, and the test checks that `rf` and `server`
are imported from the fresh venv, so every data file the server reads must have come in the wheel.
"""

from __future__ import annotations

import pathlib
import re
import shutil
import subprocess
import sys
import sysconfig
import threading
import time
import urllib.request
import zipfile

import pytest

from conftest import REPO, require
from server.threaded import free_port

SHIPPED = [
    "server/web/index.html",
    "server/web/console.js",
    "server/web/console.css",
    "server/web/favicon.svg",
    "rf/configs/sim_maze.yaml",
    "rf/configs/maze.yaml",
    "rf/configs/turtlebot3_rosbridge.yaml",
    "rf/configs/turtlebot3_opencr.yaml",
    "rf/configs/turtlebot3_zedm_stereo.yaml",
]


def clean_clone_copy(dest: pathlib.Path) -> None:
    """The files a clean clone (plus not-yet-committed, not-ignored work) holds, copied to `dest`."""
    require("git", shutil.which("git") is not None and (REPO / ".git").exists(), "the tests run in a git checkout")
    listed = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                            cwd=REPO, capture_output=True, check=True).stdout  # fmt: skip
    for name in filter(None, listed.decode().split("\0")):
        source = REPO / name
        if source.is_file():  # a file deleted but not yet staged is listed and absent
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, dest / name)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> pathlib.Path:
    src, dist = tmp_path_factory.mktemp("src"), tmp_path_factory.mktemp("dist")
    clean_clone_copy(src)
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation",
                    "--wheel-dir", str(dist), str(src)], check=True, timeout=300)  # fmt: skip
    (built,) = dist.glob("reality_fusion-*.whl")
    return built


def test_wheel_carries_the_web_assets_configs_and_licence(wheel: pathlib.Path) -> None:
    names = set(zipfile.ZipFile(wheel).namelist())
    missing = [name for name in SHIPPED if name not in names]
    assert not missing, f"not in {wheel.name}: {missing}"
    assert any(re.fullmatch(r"reality_fusion-[^/]+\.dist-info/licenses/LICENSE", n) for n in names), sorted(names)
    assert not any(n.startswith(("tests/", "bench/")) for n in names)


def test_installed_wheel_serves_the_console(wheel: pathlib.Path, tmp_path: pathlib.Path) -> None:
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    python = venv / "bin" / "python"
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "--quiet", "--no-deps",
                    str(wheel)], check=True, timeout=300)  # fmt: skip
    site = subprocess.run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          capture_output=True, text=True, check=True).stdout.strip()  # fmt: skip
    (pathlib.Path(site) / "borrowed_dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    env = {"PATH": f"{venv / 'bin'}:/usr/bin:/bin", "HOME": str(tmp_path), "CI": "1"}

    where = subprocess.run([python, "-c", "import rf, server; print(rf.__file__); print(server.__file__)"],
                           cwd=tmp_path, env=env, capture_output=True, text=True, check=True).stdout.split()  # fmt: skip
    assert all(pathlib.Path(p).is_relative_to(venv) for p in where), where
    version = subprocess.run([venv / "bin" / "rf", "--version"], cwd=tmp_path, env=env, capture_output=True,
                             text=True, check=True)  # fmt: skip
    assert version.stdout.strip() == "rf (reality-fusion) 0.1.0"

    served = subprocess.Popen([venv / "bin" / "rf", "serve", "--port", "0", "--viser-port", str(free_port())],
                              cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)  # fmt: skip
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(served.stderr.readline, "")), daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 240  # a fresh install compiles its numba kernels once
        url = None
        while url is None and time.monotonic() < deadline and served.poll() is None:
            found = [m for line in list(lines) if (m := re.search(r"console at (http://\S+/)", line))]
            url = found[0].group(1) if found else None
            time.sleep(0.2)
        assert url, f"no 'console at' line; rf serve said:\n{''.join(lines)}"
        assert any("rf/configs/sim_maze.yaml" in line and str(venv) in line for line in lines), "".join(lines)
        page = fetch(url, deadline)
        assert "<title>" in page and "/static/console.js" in page
        assert "function" in fetch(url + "static/console.js", deadline)
        assert '"link_state"' in fetch(url + "api/v1/state", deadline)
    finally:
        served.terminate()
        served.wait(timeout=30)
        reader.join(timeout=5)


def fetch(url: str, deadline: float) -> str:
    """GET `url` as text, retrying while the server is still starting."""
    while True:
        try:
            with urllib.request.urlopen(url, timeout=10) as response:
                assert response.status == 200, url
                return response.read().decode()
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)
