"""Only here because pyproject.toml cannot combine package discovery with a
mapped package: the Hydra configs live at the repository root (conf/) yet ship
inside the package as ``flexid.conf``, so ``pkg://flexid.conf`` resolves for
editable and wheel installs alike. The Hydra sweeper ships too, under the ``hydra_plugins``
namespace package (no ``__init__.py``, so find_packages passes it by), where Hydra looks for
plugins."""
from setuptools import find_packages, setup

setup(
    package_dir={"": "src", "flexid.conf": "conf"},
    packages=find_packages("src") + ["flexid.conf", "hydra_plugins", "hydra_plugins.flexid_optuna_sweeper"],
)
