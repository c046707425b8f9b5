"""A window model that sees some states only relative to the window's last row
(``relative_states``): the kinematic states the dynamics do not depend on."""
from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from flexid.data.normalization import Normalizer


class RelativeStates(nn.Module):
    """``model`` fed each window's ``columns`` as their change from the window's last row, in
    units of the column's one-row increment spread: ``(x_i − x_last) · scale``.

    Why: a flat-earth aircraft's equations of motion do not contain its altitude (the air's
    density changes about 1 % per 100 m), so a model that sees it can only learn what altitude
    the training sorties happened to be flown at. On the default campaign ``best_ffnn
    channels=rigid`` ran away over every segment of the held-out sortie flown 26 m above the
    highest training one (eolo-sim-08: pooled segment NRMSE 73); the same sortie with its
    altitude lowered by 60 m, physics otherwise unchanged, stayed bounded (0.60–1.05 per
    segment). The change over the window still tells the climb rate, and the next altitude is
    the increment predicted over the absolute current one (increment targets: the decoding adds
    the current state, which this model does not need to see).

    ``columns``: feature columns; ``scale``: per column, ``feature_std / target_std`` of the
    target the column is the current value of (normalised feature units to one-row increment
    spreads), a buffer so it travels with the weights. Same contract as ``model``:
    ``(batch, window, input_size) -> (batch, output_size)``.
    """

    def __init__(self, model: nn.Module, columns: Sequence[int], scale: torch.Tensor):
        super().__init__()
        self.model = model
        self.register_buffer("columns", torch.as_tensor(list(columns), dtype=torch.long))
        self.register_buffer("scale", torch.as_tensor(scale, dtype=torch.float32).clone())

    @classmethod
    def of(cls, model: nn.Module, normalizer: Normalizer, names: Sequence[str]) -> "RelativeStates":
        """Over ``model``, for the feature columns named ``names`` (each a fed-back state whose
        increment is the target of the same name: increment targets only, checked by the
        caller). Rebuilt from a checkpoint, ``scale`` is the saved one, not this normalizer's."""
        features, target_names = list(normalizer.feature_names), list(normalizer.target_names)
        columns = [features.index(n) for n in names]
        targets = [target_names.index(n) for n in names]
        scale = normalizer.feature_std[columns] / normalizer.target_std[targets]
        return cls(model, columns, scale)

    def relative(self, x: torch.Tensor) -> torch.Tensor:
        """The windows ``x`` with ``columns`` relative to their last row (out of place)."""
        states = x.index_select(2, self.columns)
        return x.index_copy(2, self.columns, (states - states[:, -1:]) * self.scale)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.model(self.relative(x))
