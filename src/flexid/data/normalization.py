"""Standardisation of network inputs and targets, carried by the model so checkpoints stand alone.

The statistics are buffers: they travel in the ``state_dict`` (and so in every Lightning
checkpoint) beside the weights, and a checkpoint alone maps network outputs back to physical
units. They are fitted on training sorties only: validation and test data never leak into them.

Shapes: features ``(..., n_features)``, targets ``(..., n_targets)``; every method broadcasts
over the leading dimensions.
"""
from __future__ import annotations

import itertools
from typing import Iterable, Iterator, Sequence

import numpy as np
import torch
from torch import nn

# A column whose training std is at most MIN_STD_RELATIVE * max(1, |mean|) (in its own physical
# unit) is treated as dead: it is centred but not scaled (std := 1). Dividing by a near-zero std
# would turn the first wiggle of that channel at validation or test time into an input of
# thousands of standard deviations. The factor sits well below float32 resolution (~1e-7
# relative), so any channel that really moves keeps its own scale.
MIN_STD_RELATIVE = 1e-6

TARGET_MODES = ("absolute", "increment")


def _moments(chunks: Iterable[np.ndarray], width: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Mean and population std over the rows of all chunks, in float64.

    Chunks are merged with Chan et al.'s pairwise update, so the result does not depend on how
    the rows are split into chunks (up to rounding) and never forms a large sum of squares.
    """
    count, mean, m2 = 0, np.zeros(width), np.zeros(width)
    for chunk in chunks:
        chunk = np.asarray(chunk, dtype=np.float64).reshape(-1, width)
        n = len(chunk)
        if n == 0:
            continue
        chunk_mean = chunk.mean(axis=0)
        chunk_m2 = ((chunk - chunk_mean) ** 2).sum(axis=0)
        delta = chunk_mean - mean
        total = count + n
        mean = mean + delta * (n / total)
        m2 = m2 + chunk_m2 + delta**2 * (count * n / total)
        count = total
    if count == 0:
        raise ValueError("cannot fit a normalizer on zero rows")
    return mean, np.sqrt(m2 / count), count


def _as_chunks(data) -> tuple[int, Iterator[np.ndarray]]:
    """The columns of the first chunk, and every chunk as an iterator: a generator of chunks is
    consumed once, chunk by chunk, so a memory-mapped campaign's never all sit in memory."""
    chunks = iter([np.asarray(data)] if isinstance(data, (np.ndarray, torch.Tensor)) else data)
    first = next(chunks, None)
    if first is None:
        raise ValueError("cannot fit a normalizer on zero rows")
    return np.asarray(first).shape[-1], itertools.chain([first], chunks)


class Normalizer(nn.Module):
    """Per-column mean/std of features and targets, as buffers.

    ``target_mode``: ``"absolute"`` (targets are the state at the target row) or ``"increment"``
    (targets are the state at the target row minus the state at the window's last row). In
    increment mode ``target_source[j]`` is the feature column holding target ``j``'s current
    value, so :meth:`absolute_targets` can add it back.
    """

    def __init__(self, n_features: int, n_targets: int, feature_names: Sequence[str] = (),
                 target_names: Sequence[str] = (), target_mode: str = "absolute"):
        super().__init__()
        if target_mode not in TARGET_MODES:
            raise ValueError(f"target_mode must be one of {TARGET_MODES}, got '{target_mode}'")
        self.register_buffer("feature_mean", torch.zeros(n_features))
        self.register_buffer("feature_std", torch.ones(n_features))
        self.register_buffer("target_mean", torch.zeros(n_targets))
        self.register_buffer("target_std", torch.ones(n_targets))
        self.register_buffer("target_source", torch.full((n_targets,), -1, dtype=torch.long))
        self.feature_names = tuple(feature_names)
        self.target_names = tuple(target_names)
        self.target_mode = target_mode

    @classmethod
    def fit(cls, features, targets, *, feature_circular: Sequence[bool] | None = None,
            target_circular: Sequence[bool] | None = None, feature_names: Sequence[str] = (),
            target_names: Sequence[str] = (), target_mode: str = "absolute",
            target_source: Sequence[int] | None = None) -> "Normalizer":
        """Fit on training rows: ``features`` ``(rows, n_features)`` and ``targets``
        ``(rows, n_targets)``, each an array or a sequence or iterator of arrays (e.g. one per
        segment; an iterator is read once, chunk by chunk).

        Circular columns (the sin and cos of a wrapping angle) keep mean 0 and std 1: they are
        left as they are, so the pair stays on the unit circle inside the network, where atan2
        decodes it and a model may constrain or penalise its norm. Per-column standardisation
        would also depend on which headings the training sorties happened to fly (mostly north
        gives cos ψ a mean near 1 and a tiny std) and stretch the circle into an off-centre
        ellipse.
        """
        (n_features, features), (n_targets, targets) = _as_chunks(features), _as_chunks(targets)
        norm = cls(n_features, n_targets, feature_names, target_names, target_mode)
        for prefix, chunks, width, circular in (("feature", features, n_features, feature_circular),
                                                ("target", targets, n_targets, target_circular)):
            mean, std, _ = _moments(chunks, width)
            dead = std <= MIN_STD_RELATIVE * np.maximum(1.0, np.abs(mean))
            std[dead] = 1.0
            if circular is not None:
                circular = np.asarray(circular, dtype=bool)
                mean[circular], std[circular] = 0.0, 1.0
            getattr(norm, f"{prefix}_mean").copy_(torch.from_numpy(mean))
            getattr(norm, f"{prefix}_std").copy_(torch.from_numpy(std))
        if target_source is not None:
            norm.target_source.copy_(torch.as_tensor(target_source, dtype=torch.long))
        if target_mode == "increment" and bool((norm.target_source < 0).any()):
            raise ValueError("increment targets need target_source: each target's column among the features")
        return norm

    @classmethod
    def from_state_dict(cls, state_dict, prefix: str = "") -> "Normalizer":
        """Rebuild from a (checkpoint's) state dict; ``prefix`` e.g. ``"normalizer."``."""
        n_features = state_dict[prefix + "feature_mean"].shape[0]
        n_targets = state_dict[prefix + "target_mean"].shape[0]
        norm = cls(n_features, n_targets)
        norm.load_state_dict({k[len(prefix):]: v for k, v in state_dict.items() if k.startswith(prefix)})
        return norm

    # Names and the target mode travel in the state dict too (``_extra_state``).
    def get_extra_state(self) -> dict:
        return {"feature_names": list(self.feature_names), "target_names": list(self.target_names),
                "target_mode": self.target_mode}

    def set_extra_state(self, state: dict) -> None:
        if not isinstance(state, dict):  # load_state_dict's callers report a TypeError as a bad checkpoint
            raise TypeError(f"normalizer._extra_state must be a dict of names and target_mode, got {type(state).__name__}")
        self.feature_names = tuple(state.get("feature_names", ()))
        self.target_names = tuple(state.get("target_names", ()))
        self.target_mode = state.get("target_mode", "absolute")

    def normalize_inputs(self, features: torch.Tensor) -> torch.Tensor:
        return (features - self.feature_mean) / self.feature_std

    def denormalize_inputs(self, features: torch.Tensor) -> torch.Tensor:
        return features * self.feature_std + self.feature_mean

    def normalize_targets(self, targets: torch.Tensor) -> torch.Tensor:
        return (targets - self.target_mean) / self.target_std

    def denormalize_targets(self, targets: torch.Tensor) -> torch.Tensor:
        """Network targets → physical units (an increment in increment mode)."""
        return targets * self.target_std + self.target_mean

    def absolute_targets(self, x: torch.Tensor, y: torch.Tensor, columns: torch.Tensor | None = None) -> torch.Tensor:
        """The absolute state at the target row, in physical units (ψ still as sin, cos).

        ``x``: normalised inputs ``(batch, window, n_features)``; ``y``: normalised targets or
        predictions ``(batch, n_targets)``. In increment mode the state at the window's last row
        (read from ``x``) is added to the denormalised increment. ``columns`` (target indices)
        restricts both ``y`` and the result to those targets.
        """
        if columns is None:
            y = self.denormalize_targets(y)
            source = self.target_source
        else:
            y = y[..., columns] * self.target_std[columns] + self.target_mean[columns]
            source = self.target_source[columns]
        if self.target_mode == "increment":
            current = x[..., -1, source] * self.feature_std[source] + self.feature_mean[source]
            y = y + current
        return y

    def extra_repr(self) -> str:
        return f"features={self.feature_mean.numel()}, targets={self.target_mean.numel()}, target_mode={self.target_mode}"
