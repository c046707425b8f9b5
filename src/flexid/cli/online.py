"""flexid-online: a recursive learner streamed over held-out sorties, learning at every sample.

    flexid-online learner=mran
    flexid-online -m learner=rls,mlp,hmlp,rbf,mran,emran
    flexid-online learner=multinet
"""
from __future__ import annotations

from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from flexid.cli import exit_on_flexid_error


@hydra.main(config_path="pkg://flexid.conf", config_name="online", version_base="1.3")
@exit_on_flexid_error("flexid-online")
def main(cfg: DictConfig) -> None:
    from flexid.evaluation.report import channel_table, summary_table
    from flexid.online.replay import replay, write_outputs

    run_dir = Path(HydraConfig.get().runtime.output_dir)
    metrics, traces, summary = replay(cfg, run_dir)
    report = write_outputs(run_dir, metrics, traces, summary, list(cfg.trace_channels), tensorboard=cfg.tensorboard)
    print(f"\n{cfg.learner_name} on held-out {', '.join(t.sortie_id for t in traces)}: mean over outputs, pooled")
    print(summary_table(metrics, subject=summary["subject"]))
    print(f"\n{channel_table(metrics, 'one_step', subject=summary['subject'])}")
    if "switching_count" in summary:
        print("\nMSE on normalised targets: " + ", ".join(f"{k} {v:.4g}" for k, v in summary["normalised_mse"].items()))
        print("switches (criterion 1, criterion 2) per sortie: "
              + ", ".join(f"{s} {c['criterion 1']}/{c['criterion 2']}" for s, c in summary["switching_count"].items()))
    print("\n%RMSE (mean over outputs): " + ", ".join(f"{k} {v['mean']:.3g}" for k, v in summary["pct_rmse"].items()))
    print(f"per-step time: mean {summary['mean_ms']:.3f} ms, median {summary['median_ms']:.3f} ms, "
          f"max {summary['max_ms']:.3f} ms (sample period {summary['sample_period_ms']:.0f} ms); "
          f"hidden units at the end: {summary['final_units']}")
    print(f"report: {report}")


if __name__ == "__main__":
    main()
