"""flexid-train: train a network on a campaign's training sorties (Hydra command line).

    flexid-train model=lstm data.window=100 trainer.max_epochs=30
    flexid-train -m model=ffnn,lstm seed=1,2,3
"""
from __future__ import annotations

import logging

import hydra
from omegaconf import DictConfig

from flexid.cli import exit_on_flexid_error


@hydra.main(config_path="pkg://flexid.conf", config_name="train", version_base="1.3")
@exit_on_flexid_error("flexid-train")
def main(cfg: DictConfig) -> float | None:
    from flexid.training.run import train  # after Hydra has parsed the command line: --help stays fast

    # Lightning prints through its own console handler; Hydra's root handler would repeat it.
    for name in ("lightning.pytorch", "lightning.fabric"):
        logging.getLogger(name).propagate = False
    metrics = train(cfg)
    return metrics.get(cfg.optimized_metric)


if __name__ == "__main__":
    main()
