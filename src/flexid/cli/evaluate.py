"""flexid-evaluate: a trained run on held-out sorties, against persistence and a linear ARX.

    flexid-evaluate run=outputs/demo/ffnn
    flexid-evaluate run=outputs/demo/lstm data.test_sorties=[eolo-sim-09]
    flexid-evaluate run=outputs/demo/ffnn predictions=mcap    # + predictions/<sortie>.mcap for Foxglove
"""
from __future__ import annotations

from pathlib import Path

import hydra
from omegaconf import DictConfig

from flexid.cli import exit_on_flexid_error


@hydra.main(config_path="pkg://flexid.conf", config_name="evaluate", version_base="1.3")
@exit_on_flexid_error("flexid-evaluate")
def main(cfg: DictConfig) -> None:
    from flexid.data.channels import ChannelSet
    from flexid.evaluation.evaluate import evaluate
    from flexid.evaluation.report import channel_table, summary_table, write_outputs

    evaluation = evaluate(cfg)
    out_dir = Path(cfg.out_dir) if cfg.out_dir else evaluation.run_dir / "evaluation"
    channels = ChannelSet.from_config(evaluation.channels_config)
    paths = write_outputs(evaluation, out_dir, channels, draw=cfg.figures, tensorboard=cfg.tensorboard)
    held_out = ", ".join(s.id + (" (LEAKED)" if s.seen_in else "") for s in evaluation.sorties)
    print(f"\n{evaluation.run} ({evaluation.model}) on held-out {held_out}: mean over outputs, pooled; "
          f"{evaluation.free_run_mode} free-run")
    print(summary_table(evaluation.metrics))
    print(f"\none-step per channel:\n{channel_table(evaluation.metrics, 'one_step')}")
    print(f"\nreport: {paths['report.md']}\nmetrics: {paths['metrics.csv']}")
    logs = [str(path) for name, path in paths.items() if name.startswith("predictions/")]
    if logs:
        print(f"predictions (open in Foxglove): {', '.join(logs)}")
    if cfg.tensorboard:
        print(f"TensorBoard: tensorboard --logdir {evaluation.run_dir / 'tensorboard'}")


if __name__ == "__main__":
    main()
