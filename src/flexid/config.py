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


# Runs written before the package was laid out by stage (flexid 0.1.0 up to the layout change)
# name classes by their old module paths: each maps to where the class lives now, so their
# checkpoints load and evaluate unchanged.
LEGACY_TARGETS = {
    "flexid.models.FFNN": "flexid.models.ffnn.FFNN",
    "flexid.models.LSTMNet": "flexid.models.lstm.LSTMNet",
    "flexid.models.NARX": "flexid.models.narx.NARX",
    "flexid.datamodule.SortieDataModule": "flexid.data.datamodule.SortieDataModule",
    "flexid.levenberg_marquardt.LMSettings": "flexid.training.levenberg_marquardt.LMSettings",
}
LEGACY_MODULES = {"flexid.recursive.": "flexid.online.recursive.", "flexid.multinet.": "flexid.online.multinet."}


def upgrade_run_config(config: dict) -> dict:
    """A run's saved config (a plain container) in today's layout: old ``_target_`` class paths
    mapped to their new ones, and the old ``data.derive: coefficients`` (with its
    ``data.savgol_window_s``) to the derivation it now names. Returns a new container."""
    def walk(node):
        if isinstance(node, dict):
            node = {k: walk(v) for k, v in node.items()}
            target = node.get("_target_")
            if isinstance(target, str):
                target = LEGACY_TARGETS.get(target, target)
                for old, new in LEGACY_MODULES.items():
                    if target.startswith(old):
                        target = new + target[len(old):]
                node["_target_"] = target
            return node
        if isinstance(node, list):
            return [walk(v) for v in node]
        return node

    config = walk(config)
    data = config.get("data")
    if isinstance(data, dict) and "savgol_window_s" in data:
        savgol = data.pop("savgol_window_s")
        if data.get("derive") == "coefficients":
            data["derive"] = {"_target_": "flexid.aero.coefficients.CoefficientDerivation", "savgol_window_s": savgol}
    return config
