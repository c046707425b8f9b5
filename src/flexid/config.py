"""Where flexid's Hydra configs live, and composing them outside a Hydra app."""
from __future__ import annotations

from omegaconf import DictConfig

# conf/ at the repository root ships as the package flexid.conf (see setup.py).
CONFIG_MODULE = "flexid.conf"


def compose(config_name: str, overrides: list[str] | None = None) -> DictConfig:
    """Compose ``conf/<config_name>.yaml`` with overrides; works inside a running Hydra app too."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_module
    from hydra.core.global_hydra import GlobalHydra

    if GlobalHydra.instance().is_initialized():
        return hydra_compose(config_name, overrides=overrides or [])
    with initialize_config_module(CONFIG_MODULE, version_base="1.3"):
        return hydra_compose(config_name, overrides=overrides or [])
