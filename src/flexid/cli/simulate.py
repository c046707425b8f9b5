"""flexid-simulate: generate the simulated EOLO flight-test campaign (conf/simulate.yaml).

    flexid-simulate                                   # data/eolo_sim/, the default campaign
    flexid-simulate out_dir=/tmp/x campaign.n_sorties=2 campaign.duration_s=60
    flexid-simulate overwrite=true                    # replace a different campaign in out_dir

Writes one <sortie_id>.mcap per sortie and manifest.yaml (split, fingerprint) beside them. If
out_dir already holds this exact campaign it does nothing; if it holds a different one it
refuses unless overwrite=true.
"""
from __future__ import annotations

import logging
import sys

import hydra
from omegaconf import DictConfig, OmegaConf

from flexid.errors import FlexidError


@hydra.main(config_path="pkg://flexid.conf", config_name="simulate", version_base="1.3")
def main(cfg: DictConfig) -> None:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    from flexid.simulator.campaign import generate_campaign

    plain = OmegaConf.to_container(cfg, resolve=True)
    try:
        manifest = generate_campaign(plain)
    except FlexidError as error:
        print(f"flexid-simulate: {error}", file=sys.stderr)
        sys.exit(2)
    minutes = sum(s["duration_s"] for s in manifest["sorties"]) / 60
    samples = sum(s["samples"] for s in manifest["sorties"])
    print(f"{len(manifest['sorties'])} sorties, {minutes:.1f} min, {samples} samples in {cfg.out_dir} "
          f"(split: {', '.join(f'{k} {len(v)}' for k, v in manifest['split'].items())})")


if __name__ == "__main__":
    main()
