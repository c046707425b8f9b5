"""Training a network on windows: the one LightningModule (loss, metrics, logging, optimizers),
the Levenberg–Marquardt trainer, the run (``train``, ``load_checkpoint``), its folder's lock,
its figures, and a sweep trial's pruning by its validation metric.

Reads the data module and a model from ``conf/``; hands on a run folder with its checkpoints,
which carry the config, the channel names and the normalizer.
"""
