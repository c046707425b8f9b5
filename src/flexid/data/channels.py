"""Channel sets: which logged signals exist, which a network sees, and which it predicts.

A channel set is configuration (``conf/channels/*.yaml``) checked against a typed schema, so a
misspelt channel fails when the set is built, naming the culprit, instead of silently training on
the wrong columns.

Feature assembly turns a sortie's frame into the network's float32 matrix. Heading is the one
circular channel: ψ jumps by 360° when it crosses ±180°, which a network reads as a violent
manoeuvre, so it enters and leaves the network as the pair (sin ψ, cos ψ) and is decoded with
atan2 (reference study §4; SPEC §1).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Mapping

import numpy as np
import pandas as pd
from hydra.core.config_store import ConfigStore
from omegaconf import OmegaConf

from flexid.errors import ChannelError


@dataclass
class ChannelSpec:
    name: str
    unit: str
    group: str
    description: str
    wraps: bool = False  # circular angle in degrees, (-180, 180]


@dataclass
class ChannelSetConfig:
    """Typed schema behind ``conf/channels/*.yaml``."""

    name: str
    topics: dict[str, str]  # group -> sortie-file topic
    channels: list[ChannelSpec]
    outputs: list[str]
    inputs: list[str] | None = None  # None: every channel, in schema order
    # "wing_aided": inputs outside the controls that are not outputs stay measured in free-run.
    # "simulation": each of them becomes an output too, predicted and fed back, so free-run is
    # driven by the controls alone (the declared outputs stay the ones the headline mean is over).
    free_run_mode: str = "wing_aided"


ConfigStore.instance().store(group="channels", name="schema", node=ChannelSetConfig)

FREE_RUN_MODES = ("wing_aided", "simulation")
# The group whose channels are exogenous: commanded, not a response of the aircraft.
CONTROLS_GROUP = "controls"


def wrap_deg(angle_deg):
    """Wrap degrees into (-180, 180]."""
    wrapped = np.mod(np.asarray(angle_deg, dtype=np.float64) + 180.0, 360.0) - 180.0
    return np.where(wrapped == -180.0, 180.0, wrapped)


@dataclass(frozen=True)
class ChannelSet:
    """A validated channel set.

    ``inputs`` and ``outputs`` are logged channel names; ``feature_names`` and ``target_names``
    are the network's columns, with each wrapping channel ``x`` split into ``x_sin`` and ``x_cos``.
    ``scored``: the outputs a headline mean is over (empty: all of them); in simulation mode the
    declared outputs, not the responses added to them.
    """

    name: str
    specs: tuple[ChannelSpec, ...]
    topics: Mapping[str, str]
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    scored: tuple[str, ...] = ()
    _by_name: Mapping[str, ChannelSpec] = field(repr=False, compare=False, default=None)

    def __post_init__(self):
        by_name: dict[str, ChannelSpec] = {}
        for spec in self.specs:
            if spec.name in by_name:
                raise ChannelError(f"channel set '{self.name}': channel '{spec.name}' is defined twice")
            if spec.group not in self.topics:
                raise ChannelError(
                    f"channel set '{self.name}': channel '{spec.name}' is in group '{spec.group}', "
                    f"which has no topic; known groups: {sorted(self.topics)}"
                )
            by_name[spec.name] = spec
        object.__setattr__(self, "_by_name", by_name)
        for role, names in (("inputs", self.inputs), ("outputs", self.outputs)):
            if not names:
                raise ChannelError(f"channel set '{self.name}': '{role}' is empty")
            for name in names:
                self._check_known(name, role)
            duplicated = sorted({n for n in names if names.count(n) > 1})
            if duplicated:
                raise ChannelError(f"channel set '{self.name}': {role} list {duplicated} more than once")
        if not self.scored:
            object.__setattr__(self, "scored", tuple(self.outputs))
        unknown = [n for n in self.scored if n not in self.outputs]
        if unknown:
            raise ChannelError(f"channel set '{self.name}': scored outputs {unknown} are not among its outputs")

    def _check_known(self, name: str, role: str | None = None) -> None:
        if name not in self._by_name:
            import difflib

            close = difflib.get_close_matches(name, list(self._by_name), n=1)
            hint = f"; did you mean '{close[0]}'?" if close else ""
            where = f" in {role}" if role else ""
            raise ChannelError(
                f"channel set '{self.name}': unknown channel '{name}'{where}{hint} "
                f"(known channels are listed in conf/channels/{self.name}.yaml)"
            )

    @classmethod
    def from_config(cls, cfg: Any) -> "ChannelSet":
        """Build from a ``ChannelSetConfig``-shaped mapping (an OmegaConf node or a plain dict)."""
        typed = OmegaConf.merge(OmegaConf.structured(ChannelSetConfig), cfg)
        plain = OmegaConf.to_container(typed, resolve=True)
        specs = tuple(ChannelSpec(**c) for c in plain["channels"])
        inputs = plain["inputs"] if plain["inputs"] is not None else [s.name for s in specs]
        mode, declared = plain["free_run_mode"], list(plain["outputs"])
        if mode not in FREE_RUN_MODES:
            raise ChannelError(f"channel set '{plain['name']}': free_run_mode={mode!r}; expected one of "
                               f"{', '.join(FREE_RUN_MODES)}")
        channels = cls(name=plain["name"], specs=specs, topics=dict(plain["topics"]), inputs=tuple(inputs),
                       outputs=tuple(declared))
        if mode == "simulation":  # every measured response becomes a predicted, fed-back output
            channels = cls(name=channels.name, specs=specs, topics=channels.topics, inputs=channels.inputs,
                           outputs=channels.outputs + channels.measured_responses, scored=channels.outputs)
        return channels

    def spec(self, name: str) -> ChannelSpec:
        self._check_known(name)
        return self._by_name[name]

    @property
    def channel_names(self) -> tuple[str, ...]:
        """Every channel the set defines, in schema order."""
        return tuple(s.name for s in self.specs)

    @cached_property
    def required(self) -> tuple[str, ...]:
        """Channels a sortie must carry for this set: inputs, then outputs not among them."""
        return self.inputs + tuple(n for n in self.outputs if n not in self.inputs)

    @cached_property
    def measured_responses(self) -> tuple[str, ...]:
        """Inputs that free-run keeps measured although they are no controls: the aircraft's
        responses (wing signals) that drive a wing-aided free-run."""
        return tuple(n for n in self.inputs if n not in self.outputs and self._by_name[n].group != CONTROLS_GROUP)

    @property
    def free_run_mode(self) -> str:
        """``"simulation"`` when free-run is driven by the controls alone, else ``"wing-aided"``."""
        return "wing-aided" if self.measured_responses else "simulation"

    def topic(self, name: str) -> str:
        return self.topics[self.spec(name).group]

    @staticmethod
    def _expand(names, by_name) -> tuple[str, ...]:
        columns: list[str] = []
        for name in names:
            stem = name.removesuffix("_deg")  # sin and cos carry no unit
            columns += [f"{stem}_sin", f"{stem}_cos"] if by_name[name].wraps else [name]
        return tuple(columns)

    @cached_property
    def feature_names(self) -> tuple[str, ...]:
        return self._expand(self.inputs, self._by_name)

    @cached_property
    def target_names(self) -> tuple[str, ...]:
        return self._expand(self.outputs, self._by_name)

    def _matrix(self, frame: pd.DataFrame, names, dtype=np.float32) -> np.ndarray:
        missing = [n for n in names if n not in frame.columns]
        if missing:
            raise ChannelError(f"channel set '{self.name}' needs channels the frame lacks: {missing}")
        columns = []
        for name in names:
            values = frame[name].to_numpy(dtype=np.float64)
            if self._by_name[name].wraps:
                radians = np.deg2rad(values)
                columns += [np.sin(radians), np.cos(radians)]
            else:
                columns.append(values)
        return np.stack(columns, axis=1).astype(dtype)

    def features(self, frame: pd.DataFrame, dtype=np.float32) -> np.ndarray:
        """Frame → (samples, len(feature_names)) float32 (or ``dtype``: flexid-export's float64
        graphs are checked against float64 features), wrapping channels as (sin, cos)."""
        return self._matrix(frame, self.inputs, dtype)

    def targets(self, frame: pd.DataFrame) -> np.ndarray:
        """Frame → (samples, len(target_names)) float32, wrapping channels as (sin, cos)."""
        return self._matrix(frame, self.outputs)

    def decode_targets(self, targets: np.ndarray) -> pd.DataFrame:
        """Inverse of :meth:`targets`: (samples, len(target_names)) → one column per output, in
        physical units; wrapping channels come back through atan2 in (-180, 180]."""
        targets = np.asarray(targets)
        if targets.ndim != 2 or targets.shape[1] != len(self.target_names):
            raise ChannelError(
                f"channel set '{self.name}': expected targets of shape (samples, {len(self.target_names)}), "
                f"got {targets.shape}"
            )
        decoded: dict[str, np.ndarray] = {}
        column = 0
        for name in self.outputs:
            if self._by_name[name].wraps:
                sin, cos = targets[:, column].astype(np.float64), targets[:, column + 1].astype(np.float64)
                decoded[name] = wrap_deg(np.rad2deg(np.arctan2(sin, cos)))
                column += 2
            else:
                decoded[name] = targets[:, column].astype(np.float64)
                column += 1
        return pd.DataFrame(decoded)


def load_channel_set(name: str = "eolo", overrides: list[str] | None = None) -> ChannelSet:
    """Compose ``conf/channels/<name>.yaml`` outside a Hydra app (command-line tools, notebooks)."""
    from hydra.errors import MissingConfigException

    from flexid.config import compose

    try:
        cfg = compose(f"channels/{name}", overrides=overrides)
    except MissingConfigException:
        raise ChannelError(f"no channel set '{name}': expected conf/channels/{name}.yaml") from None
    return ChannelSet.from_config(cfg.channels)
