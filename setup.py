"""What pyproject.toml cannot say: the package mapping of web/ and configs/, and the XR bundle's build.

The repository keeps the pages in web/ and the shipped configs in configs/ (the layout of the
design card); the code finds them through `importlib.resources` as `server.web` and `rf.configs`,
so the wheel carries them at server/web/ and rf/configs/, and an editable install maps those two
package names to the two folders.

The headset page (/xr/) runs on a bundle esbuild makes from web/xr/ and the npm packages
(web/xr/dist/xr.js, not in git). Every build (wheel, `pip install .`, `pip install -e .`, sdist)
makes it first with `npm ci` (skipped while node_modules matches package-lock.json) and
`npm run build`, or, with no npm here, uses the bundle already built (an sdist carries one, so a
wheel built from it needs no Node), or refuses in one line: a wheel without it would serve a
headset page that never loads. Everything else is in pyproject.toml.
"""

import os
import pathlib
import shutil
import subprocess

from setuptools import find_packages, setup
from setuptools.command.build_py import build_py
from setuptools.command.sdist import sdist
from setuptools.errors import SetupError

DATA_PACKAGES = {"server.web": "web", "rf.configs": "configs"}  # package name -> folder
HERE = pathlib.Path(__file__).resolve().parent
BUNDLES = (pathlib.Path("web", "xr", "dist", "xr.js"), pathlib.Path("web", "docs", "dist", "docs.js"))  # /xr/, /docs
NODE = "Node.js >= 18 with npm (Ubuntu 22.04's apt nodejs is 12: see README, 'Node for the XR page')"


def build_xr_bundle() -> None:
    """Make web/xr/dist/ with npm when npm is here; without npm, accept only a bundle already built."""
    npm = shutil.which("npm")
    if npm and (HERE / "package-lock.json").is_file():
        installed = HERE / "node_modules" / ".package-lock.json"  # npm's record of what node_modules holds
        if not installed.is_file() or installed.stat().st_mtime < (HERE / "package-lock.json").stat().st_mtime:
            _npm(npm, "ci", "--no-audit", "--no-fund")
        _npm(npm, "run", "build")
    missing = [str(bundle) for bundle in BUNDLES if not (HERE / bundle).is_file()]
    if missing:
        raise SetupError(f"the pages' bundles {', '.join(missing)} are missing and npm is not installed: install {NODE}, "
                         "then build again (or `npm ci && npm run build` first)")


def _npm(npm: str, *args: str) -> None:
    try:
        subprocess.run([npm, *args, "--silent"], cwd=HERE, check=True, env={**os.environ, "NO_UPDATE_NOTIFIER": "1"})
    except subprocess.CalledProcessError as exc:
        raise SetupError(f"`npm {' '.join(args)}` failed (exit {exc.returncode}) building the XR page's bundle; it needs {NODE}") from exc


class BuildPyWithBundle(build_py):
    def run(self) -> None:
        build_xr_bundle()
        super().run()


class SdistWithBundle(sdist):
    def run(self) -> None:
        build_xr_bundle()  # package data: the sdist carries web/xr/dist/ and web/docs/dist/, a wheel built from it needs no Node
        super().run()


setup(
    packages=find_packages(include=["rf", "rf.*", "server", "server.*"]) + list(DATA_PACKAGES),
    package_dir=DATA_PACKAGES,
    cmdclass={"build_py": BuildPyWithBundle, "sdist": SdistWithBundle},
)
