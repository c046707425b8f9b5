"""From flight logs to training batches: channel sets, the ``Sortie`` and its MCAP file, users'
logs imported, inspection, window starts per continuous segment, train-only normalisation, the
prefilter, and the Lightning data module that hands normalised windows to training.

Reads sortie files (and a campaign's ``manifest.yaml``); hands on windows and the normalizer.
Derived channels (``data.derive``) are a hook other stages provide (:mod:`~flexid.data.derived`).
"""
