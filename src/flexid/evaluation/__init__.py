"""Generalization on held-out sorties (SPEC §5): one-step and free-run prediction of a trained
run against persistence and a linear ARX on exactly the same samples, per output channel.
Reads a run folder and the campaign's held-out sorties; hands on metrics.csv/json, report.md,
figures and TensorBoard scalars, and the side-by-side comparison of several runs.

- :mod:`~flexid.evaluation.metrics`: RMSE, NRMSE, R², fit %, max error, skill scores.
- :mod:`~flexid.evaluation.predictors`: the network and the baselines behind one interface.
- :mod:`~flexid.evaluation.free_run`: one-step and batched free-run simulation.
- :mod:`~flexid.evaluation.evaluate`: ``flexid-evaluate``'s work: load, run, write.
- :mod:`~flexid.evaluation.report`: report.md, figures, TensorBoard.
- :mod:`~flexid.evaluation.figures`: free-run error against horizon.
- :mod:`~flexid.evaluation.compare`: ``flexid-compare``'s tables from several runs' metrics.
"""
