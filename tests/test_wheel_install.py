"""A wheel built from the checkout's files installs outside it and serves the console and the XR page
(issues 14, 23).

The wheel is built from a copy of what a clean clone holds (git's tracked and not-ignored files:
no node_modules, no XR bundle), so the build's own step (setup.py) runs `npm ci` and esbuild; a
build where npm is missing and no bundle exists refuses in one line. The wheel is installed with
`--no-deps` into a fresh venv in a temporary folder and run from there: `rf serve` with no
`--config` (the shipped simulated maze), then the console page, its script and the API are
fetched over HTTP, and Debian's Chromium loads /xr/ until the page has the scene. The venv borrows the dependencies already installed in this one through a
`.pth` path line (reinstalling torch would take minutes); that line adds folders to `sys.path`
without running the editable install's import hook, and the test checks that `rf` and `server`
are imported from the fresh venv, so every data file the server reads must have come in the wheel.
"""

from __future__ import annotations

import pathlib
import re
import shutil
import signal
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
    "server/web/xr/index.html",
    "server/web/xr/dist/xr.js",
    "server/web/docs/index.html",
    "server/web/docs/dist/docs.js",
    "rf/configs/sim_maze.yaml",
    "rf/configs/sim_fleet.yaml",
    "rf/configs/maze.yaml",
    "rf/configs/turtlebot3_rosbridge.yaml",
    "rf/configs/turtlebot3_realsense_oakd.yaml",
    "rf/configs/turtlebot3_opencr.yaml",
    "rf/configs/study_paper.yaml",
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


def build_wheel(src: pathlib.Path, dist: pathlib.Path, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                           "--wheel-dir", str(dist), str(src)], env=env, capture_output=True, text=True, timeout=600)  # fmt: skip


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> pathlib.Path:
    require("npm", shutil.which("npm") is not None, "Node.js >= 18 with npm (README, 'Node for the XR page')")
    src, dist = tmp_path_factory.mktemp("src"), tmp_path_factory.mktemp("dist")
    clean_clone_copy(src)
    assert not (src / "web" / "xr" / "dist").exists()  # the build must make the bundle itself
    built = build_wheel(src, dist)
    assert built.returncode == 0, built.stdout + built.stderr
    (wheel,) = dist.glob("reality_fusion-*.whl")
    return wheel


def test_a_build_with_no_npm_and_no_bundle_refuses_in_one_line(tmp_path: pathlib.Path) -> None:
    """No wheel that would serve a dead headset page: without npm (PATH holds nothing) and without a
    built bundle, the build stops and says what is missing and what to install."""
    src, dist, empty = tmp_path / "src", tmp_path / "dist", tmp_path / "no-tools"
    for folder in (src, dist, empty):
        folder.mkdir()
    clean_clone_copy(src)
    refused = build_wheel(src, dist, env={"PATH": str(empty), "HOME": str(tmp_path)})
    said = refused.stdout + refused.stderr
    assert refused.returncode != 0 and not list(dist.glob("*.whl")), said
    line = ("the pages' bundles web/xr/dist/xr.js, web/docs/dist/docs.js are missing and npm is not installed: "
            "install Node.js >= 18")
    assert line in said, said

    for bundle in ("xr/dist/xr.js", "docs/dist/docs.js"):  # an sdist's case: the bundles built, no npm
        (src / "web" / bundle).parent.mkdir(parents=True)
        (src / "web" / bundle).write_text("/* built elsewhere */\n")
    built = build_wheel(src, dist, env={"PATH": str(empty), "HOME": str(tmp_path)})
    assert built.returncode == 0, built.stdout + built.stderr
    (wheel,) = dist.glob("reality_fusion-*.whl")
    assert zipfile.ZipFile(wheel).read("server/web/xr/dist/xr.js") == b"/* built elsewhere */\n"


def test_wheel_carries_the_web_assets_configs_and_licence(wheel: pathlib.Path) -> None:
    names = set(zipfile.ZipFile(wheel).namelist())
    missing = [name for name in SHIPPED if name not in names]
    assert not missing, f"not in {wheel.name}: {missing}"
    assert any(re.fullmatch(r"reality_fusion-[^/]+\.dist-info/licenses/LICENSE", n) for n in names), sorted(names)
    assert not any(n.startswith(("tests/", "bench/")) for n in names)


@pytest.mark.timeout(600)  # a fresh install compiles its numba kernels; Chromium loads the 200k-splat maze
def test_installed_wheel_serves_the_console_and_the_xr_page(wheel: pathlib.Path, tmp_path: pathlib.Path) -> None:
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
                              cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)  # fmt: skip
    lines: list[str] = []  # stdout and stderr, in the order printed
    reader = threading.Thread(target=lambda: lines.extend(iter(served.stdout.readline, "")), daemon=True)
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
        xr_page_reaches_its_scene(url)
        urls = [u for line in list(lines) for u in re.findall(r"(?:https?|wss?)://\S+", line)]
        assert urls[-1] == url, f"the last URL printed is not the console's:\n{''.join(lines)}"
        served.send_signal(signal.SIGINT)  # Ctrl-C
        assert served.wait(timeout=60) == 0, "".join(lines)
        reader.join(timeout=5)
        said = "".join(lines)
        assert "Traceback" not in said and "closed closed" not in said, said
        assert "link SimLink: closed (simulator stopped)" in said and said.rstrip().endswith("stopped"), said
    finally:
        if served.poll() is None:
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


def xr_page_reaches_its_scene(url: str) -> None:
    """/xr/ of the installed server in Debian's Chromium: the bundle loads and fetches the scene."""
    from test_console_browser import CHROMIUM, CHROMIUM_ARGS
    require("chromium", pathlib.Path(CHROMIUM).exists(), "apt-get install chromium (make system-packages)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 640, "height": 400})
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(url + "xr/")
            start = time.monotonic()
            page.wait_for_function("() => window.rfxr && window.rfxr.scene.status !== 'loading'", timeout=240_000)
            scene = page.evaluate("() => window.rfxr.scene")
            assert scene["status"] == "loaded" and scene["count"] > 100_000, (scene, errors)
            print(f"/xr/ had its {scene['count']}-splat scene after {time.monotonic() - start:.1f} s")
        finally:
            browser.close()
