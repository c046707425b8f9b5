"""flexid's Hydra sweeper on Optuna's current API: ``hydra/sweeper: optuna``, what
``hparams_search=optuna`` selects (conf/hparams_search/optuna.yaml says what each setting does).

It lives under ``hydra_plugins``, a namespace package with no ``__init__.py``, because Hydra
only instantiates plugins found there. Hydra imports every public module of this package at
each start-up of any Hydra application in the environment, sweep or not, so ``config.py`` and
``optuna_sweeper.py`` import nothing heavy, not even flexid; the sweep itself, which needs
Optuna (the 'sweep' extra), is in ``_sweep.py``, and the search space in ``_search_space.py``.
"""
