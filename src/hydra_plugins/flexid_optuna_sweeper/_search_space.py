"""Hydra's sweep syntax as Optuna distributions: ``hydra.sweeper.params`` and the command line's
overrides, in that order, each a parameter's sweep (it joins the search space or replaces its
entry there) or a plain value (it fixes the parameter, and takes it out of the search space).

    choice(a, b, c), a,b,c       CategoricalDistribution([a, b, c]) (lists and dicts as their text)
    range(start, stop[, step])   IntDistribution, or FloatDistribution with a step, over the values
                                 range() yields (stop excluded, as Hydra's basic sweeper runs them)
    interval(low, high)          FloatDistribution(low, high); tag(log, ...) samples it on a log
                                 scale, tag(int, ...) draws whole numbers (IntDistribution)
"""
from __future__ import annotations

from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import Override, Transformer, ValueType
from optuna.distributions import BaseDistribution, CategoricalDistribution, FloatDistribution, IntDistribution

from flexid.errors import ConfigError


def search_space(overrides: list[str]) -> tuple[dict[str, BaseDistribution], list[str]]:
    """The distributions by parameter name (as the overrides spell it), and the overrides that
    fix a value, as given (each job receives them unchanged)."""
    distributions: dict[str, BaseDistribution] = {}
    fixed: dict[str, str] = {}
    for override in OverridesParser.create().parse_overrides(overrides):
        name = override.get_key_element()
        distributions.pop(name, None)
        fixed.pop(name, None)
        if override.is_sweep_override():
            distributions[name] = distribution(override)
        else:
            fixed[name] = override.input_line
    return distributions, list(fixed.values())


def distribution(override: Override) -> BaseDistribution:
    sweep = override.value()
    if override.is_range_sweep():
        values = list(override.sweep_iterator())
        low, high = min(values), max(values)
        if all(isinstance(v, int) for v in values):
            return IntDistribution(low, high, step=abs(sweep.step))
        return FloatDistribution(low, high, step=abs(sweep.step))
    if override.is_interval_sweep():
        log = "log" in sweep.tags
        if "int" in sweep.tags:
            return IntDistribution(round(sweep.start), round(sweep.end), log=log)
        return FloatDistribution(sweep.start, sweep.end, log=log)
    if override.is_choice_sweep() and override.value_type is not ValueType.GLOB_CHOICE_SWEEP:
        # Optuna's categories must be plain values: a list or a dict goes as its override text.
        return CategoricalDistribution(list(override.sweep_iterator(transformer=Transformer.encode)))
    raise ConfigError(f"{override.input_line}: Optuna samples choice(...), range(...) and interval(...) (in "
                      f"hydra.sweeper.params or on the command line); list the options of a glob with choice(...)")


def as_override(name: str, value) -> str:
    """A sampled value back in the override grammar, ``name=value``: a string as it was written
    (a list or a dict is a category as its override text), anything else as Hydra writes it."""
    return f"{name}={value if isinstance(value, str) else Transformer.str(value)}"
