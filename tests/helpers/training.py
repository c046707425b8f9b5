"""Training runs inside the test process: the task config flexid-train would build, trained by
``flexid.training.run.train`` without a subprocess's start-up (about 6 s of imports each)."""
from __future__ import annotations

import contextlib
import copy
from pathlib import Path

import torch

from hydra import compose, initialize_config_module
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, open_dict, read_write

from flexid.config import CONFIG_MODULE

QUICK = ["data.batch_size=32", "trainer.enable_progress_bar=false", "plot_seconds=1.0"]


def compose_run(run_dir: Path, overrides: list[str]) -> DictConfig:
    """The task config ``flexid-train`` would hand to ``train`` for these overrides, with Hydra's
    run-time config set (run folder = ``run_dir``), as Hydra's own ``run_job`` does."""
    with initialize_config_module(CONFIG_MODULE, version_base="1.3"):
        cfg = compose("train", overrides=[f"hydra.run.dir={run_dir}", *overrides], return_hydra_config=True)
    with open_dict(cfg):
        cfg.hydra.runtime.output_dir = str(run_dir)
    HydraConfig.instance().set_config(cfg)
    task = copy.deepcopy(cfg)
    with read_write(task), open_dict(task):
        del task["hydra"]
    return task


@contextlib.contextmanager
def process_state_kept():
    """Training in the test process leaves Lightning's ``deterministic=true`` on for the rest of
    the process (``torch.use_deterministic_algorithms``) and may set torch's thread count: both
    are put back, so the tests that run after a training run as they would alone."""
    deterministic = torch.are_deterministic_algorithms_enabled()
    warn_only = torch.is_deterministic_algorithms_warn_only_enabled()
    threads = torch.get_num_threads()
    try:
        yield
    finally:
        HydraConfig.instance().cfg = None
        torch.use_deterministic_algorithms(deterministic, warn_only=warn_only)
        torch.set_num_threads(threads)


def train_tiny_run(campaign: Path, run_dir: Path, *overrides: str) -> Path:
    """A few steps of ``flexid-train debug=fast`` on ``campaign`` (the run folder, checkpoints
    and all, as the command writes it), in this process; returns the run folder. The command
    line itself is tested in tests/training/test_run.py."""
    from flexid.training.run import train

    with process_state_kept():
        train(compose_run(run_dir, ["debug=fast", f"data.data_dir={campaign}", *QUICK, *overrides]))
    return run_dir
