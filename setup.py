"""What pyproject.toml cannot say: the top-level web/ and configs/ ship as the packages the code imports.

The repository keeps the pages in web/ and the shipped configs in configs/ (the layout of the
design card); the code finds them through `importlib.resources` as `server.web` and `rf.configs`,
so the wheel carries them at server/web/ and rf/configs/, and an editable install maps those two
package names to the two folders. Everything else is in pyproject.toml.
"""

from setuptools import find_packages, setup

DATA_PACKAGES = {"server.web": "web", "rf.configs": "configs"}  # package name -> folder

setup(
    packages=find_packages(include=["rf", "rf.*", "server", "server.*"]) + list(DATA_PACKAGES),
    package_dir=DATA_PACKAGES,
)
