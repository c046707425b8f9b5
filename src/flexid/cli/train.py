"""flexid-train: train a network on a campaign's training sorties (Hydra command line).

    flexid-train model=lstm data.window=100 trainer.max_epochs=30
    flexid-train -m model=ffnn,lstm seed=1,2,3
"""
from __future__ import annotations

import importlib.util
import logging
import sys

import hydra
from omegaconf import DictConfig

from flexid.cli import exit_on_flexid_error

SWEEP_LIBRARY = "optuna"  # the 'sweep' extra; the sweeper itself ships with flexid (hydra_plugins/)


@hydra.main(config_path="pkg://flexid.conf", config_name="train", version_base="1.3")
@exit_on_flexid_error("flexid-train")
def _train(cfg: DictConfig) -> float | None:
    from flexid.training.run import train  # after Hydra has parsed the command line: --help stays fast

    # Lightning prints through its own console handler; Hydra's root handler would repeat it.
    for name in ("lightning.pytorch", "lightning.fabric"):
        logging.getLogger(name).propagate = False
    metrics = train(cfg)
    return metrics.get(cfg.optimized_metric)


def main() -> float | None:
    """``hparams_search=...`` runs flexid's Optuna sweeper, which needs Optuna, an optional extra
    (it brings alembic and SQLAlchemy): without it, say how to install it, where Hydra would fail
    on an import deep inside the sweeper."""
    asked = [a for a in sys.argv[1:] if a.split("=", 1)[0].lstrip("+~") in ("hparams_search", "hydra/sweeper")
             and a.split("=", 1)[-1] not in ("null", "basic")]
    if asked and importlib.util.find_spec(SWEEP_LIBRARY) is None:
        print(f"flexid-train: error: {asked[0]} needs Optuna, flexid's 'sweep' extra: "
              "pip install -c constraints.txt -e '.[sweep]'", file=sys.stderr)
        sys.exit(2)
    return _train()


if __name__ == "__main__":
    main()
