"""Only here because pyproject.toml cannot combine package discovery with a
mapped package: the Hydra configs live at the repository root (conf/) yet ship
inside the package as ``flexid.conf``, so ``pkg://flexid.conf`` resolves for
editable and wheel installs alike."""
from setuptools import find_packages, setup

setup(
    package_dir={"": "src", "flexid.conf": "conf"},
    packages=find_packages("src") + ["flexid.conf"],
)
