"""flexid's training progress bar: tqdm's, redrawn by the clock and on an epoch's last batch,
not after every batch; and the one a run uses, Rich installed or not."""
from types import SimpleNamespace

from flexid.training import progress_bar
from flexid.training.progress_bar import ProgressBar
from tests.helpers.training import train_tiny_run


def test_the_bar_is_redrawn_by_the_clock_and_on_the_last_batch(monkeypatch):
    now = [100.0]
    monkeypatch.setattr(progress_bar.time, "monotonic", lambda: now[0])
    drawn = []
    monkeypatch.setattr(progress_bar.TQDMProgressBar, "on_train_batch_end",
                        lambda self, trainer, module, outputs, batch, batch_idx: drawn.append(batch_idx))
    bar = ProgressBar(interval_s=0.2)
    monkeypatch.setattr(ProgressBar, "train_progress_bar", SimpleNamespace(total=10))
    for batch_idx, seconds in enumerate([0.0, 0.05, 0.1, 0.25, 0.3, 0.44, 0.46, 0.5, 0.55, 0.6]):
        now[0] = 100.0 + seconds
        bar.on_train_batch_end(None, None, None, None, batch_idx)
    # the first batch, the first at >= 0.2 s after it (0.25), the first >= 0.2 s after that
    # (0.46), and the epoch's last
    assert drawn == [0, 3, 6, 9]


def test_a_run_with_its_bar_on_draws_flexids_bar(tmp_path, monkeypatch):
    """Lightning would add its Rich bar where rich is installed; a run adds flexid's instead,
    and it draws (the epoch's last batch at least)."""
    from flexid.training import run
    from tests.helpers.campaign import write_tiny_campaign

    drawn = []

    class Recording(ProgressBar):
        def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
            assert not any(type(c).__name__ == "RichProgressBar" for c in trainer.callbacks)
            drawn.append(batch_idx)
            super().on_train_batch_end(trainer, pl_module, outputs, batch, batch_idx)

    monkeypatch.setattr(run, "ProgressBar", Recording)
    # the later override wins over the helper's trainer.enable_progress_bar=false
    train_tiny_run(write_tiny_campaign(tmp_path / "campaign"), tmp_path / "run", "trainer.enable_progress_bar=true")
    assert drawn
