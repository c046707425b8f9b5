"""The networks: plain ``nn.Module``s, one file per family, all with one contract.

Shape: ``(batch, window, features) -> (batch, outputs)``, in normalised units. Every model is
built from sizes the data module reports (``input_size``, ``window``, ``output_size``, and
``state_features`` where a model needs them), never from YAML, so ``model=ffnn|lstm|narx|subnet``
changes nothing else. Reads nothing; the training stage wraps them.

- :mod:`~flexid.models.ffnn`: the study's feedforward network (table 2), optional tapped delay.
- :mod:`~flexid.models.lstm`: the stacked LSTM (table 3) with its one-row stepper, and the
  linear-activation cell of the study's faithful preset.
- :mod:`~flexid.models.narx`: the helicopter study's NARX network.
- :mod:`~flexid.models.subnet`: SUBNET, a state-space network with an encoder (deepSI's), whose
  rollout iterates its own state (``encode``, ``advance``, ``output``).

Wrappers with the same contract: :mod:`~flexid.models.linear` (the least-squares ARX and the
linear skip), :mod:`~flexid.models.start_encoder` (``dynamics_rows``) and
:mod:`~flexid.models.relative_states` (``relative_states``).
"""
