"""Derived channels: the data stage's hook for channels computed from each read sortie
(``data.derive``), windowed like logged ones.

The data stage defines what a derivation is and never names one: ``data.derive`` is built from
its ``_target_`` by Hydra (``task=coefficients`` names
:class:`flexid.aero.coefficients.CoefficientDerivation`), so no import runs from the data stage
up to the stage that computes the channels.
"""
from __future__ import annotations

from pathlib import Path
from typing import Protocol, Sequence, runtime_checkable

from flexid.data.channels import ChannelSet
from flexid.data.sortie import Sortie
from flexid.data.sortie_file import read_sortie
from flexid.errors import ConfigError, MissingChannelsError


@runtime_checkable
class Derivation(Protocol):
    """Turns a sortie into derived channels. ``repr`` identifies its settings (the data cache is
    keyed by it), so implementations are frozen dataclasses."""

    @property
    def channel_names(self) -> tuple[str, ...]:
        """Every channel it can derive."""

    def __call__(self, sortie: Sortie, keep_channels: Sequence[str], source: str) -> Sortie:
        """The derived channels of ``sortie`` with its logged ``keep_channels`` beside them, on
        its time base; ``source`` names the file in errors."""

    def assumptions(self, derived: Sortie) -> list[str]:
        """What the derivation assumed for this sortie (said when a channel could not be derived)."""


def check_derivation(derive) -> Derivation | None:
    if derive is not None and not isinstance(derive, Derivation):
        raise ConfigError(f"data.derive must be null or a derivation built from its _target_ (task=coefficients "
                          f"sets flexid.aero.coefficients.CoefficientDerivation), got {derive!r}")
    return derive


def read_derived(path: Path, channels: ChannelSet, derive: Derivation | None, sortie_id: str | None = None) -> Sortie:
    """A sortie as a channel set needs it: logged channels, or (with ``derive``) the derived
    channels beside the logged ones the set also names."""
    name = sortie_id or path.stem
    if derive is None:
        try:
            return read_sortie(path, channel_set=channels)
        except MissingChannelsError as error:
            raise ConfigError(f"sortie '{name}' cannot feed channel set '{channels.name}': {error}") from error
    derived_names = set(derive.channel_names)
    logged = [n for n in channels.required if n not in derived_names]
    sortie = read_sortie(path)
    missing = [n for n in logged if n not in sortie.frame.columns]
    if missing:
        raise ConfigError(f"sortie '{name}' ({path}) cannot feed channel set '{channels.name}': it lacks the "
                          f"logged channels {missing}")
    derived = derive(sortie, keep_channels=logged, source=str(path))
    unusable = [n for n in channels.required if derived.frame[n].isna().all()]
    if unusable:
        raise ConfigError(f"sortie '{name}' ({path}): channel set '{channels.name}' needs {unusable}, which cannot be "
                          f"derived from it ({'; '.join(derive.assumptions(derived))})")
    return derived
