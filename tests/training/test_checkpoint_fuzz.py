"""Checkpoints, damaged at random: ``load_checkpoint`` raises a FlexidError naming the file, or
returns a module that predicts.

A real checkpoint (a few steps of ``flexid-train debug=fast`` on the tiny campaign, 235 kB) is
damaged by hypothesis, derandomized so every run replays the same cases, in three ways:

- as bytes: truncated, bits flipped, a run of bytes overwritten, deleted or inserted;
- as a zip archive: an entry removed, or its content replaced;
- as the contents torch.save wrote: a key deleted from the top level, ``hyper_parameters``,
  ``run_info``, its config or the ``state_dict``; a value replaced by another plain value; a
  tensor of another shape or dtype; the normalization statistics removed; an object the safe
  loader (``weights_only=True``) refuses pickled in.

Nothing but a FlexidError may escape, and it names the checkpoint. A module that loads must
predict: ``predict_physical`` on a batch of windows of the size its run_info states returns one
row of outputs per window. The default tier runs 200 cases, ``slow`` 2000. Run with ``-s`` to
see the outcome counts.
"""
from __future__ import annotations

import copy
import datetime
import decimal
import io
import math
import pathlib
import warnings
import zipfile
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flexid.errors import FlexidError
from flexid.training.run import load_checkpoint
from tests.helpers.campaign import write_tiny_campaign
from tests.helpers.training import train_tiny_run
from tests.helpers.fuzz import REFUSED, refused_or

pytestmark = pytest.mark.filterwarnings("ignore::flexid.data.sortie.SortieWarning", "ignore::UserWarning:lightning.*")

BATCH = 3


class Foreign:
    """An object of a class the safe loader does not know."""


FOREIGN = [datetime.datetime(2026, 1, 1), decimal.Decimal("1.5"), pathlib.PurePosixPath("/tmp"), np.zeros(3), Foreign(),
           Counter(a=1), complex(1, 2), {1, 2}, frozenset([1]), b"bytes", bytearray(b"x"), range(3), slice(1, 2)]
PLAIN = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-2 ** 63, 2 ** 63 - 1), st.floats(), st.text(max_size=8),
              st.sampled_from([torch.zeros(0), torch.ones(2, 2), torch.tensor(math.nan), torch.arange(3)])),
    lambda inner: st.one_of(st.lists(inner, max_size=3), st.dictionaries(st.text(max_size=6), inner, max_size=3)),
    max_leaves=5,
)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> tuple[bytes, dict, torch.Tensor, torch.Tensor]:
    """The checkpoint's bytes, its contents, a batch of windows and the original's prediction."""
    root = tmp_path_factory.mktemp("checkpoint")
    path = train_tiny_run(write_tiny_campaign(root / "campaign"), root / "run") / "checkpoints" / "last.ckpt"
    module = load_checkpoint(path)
    sizes = module.hparams["run_info"]["sizes"]
    windows = torch.randn(BATCH, sizes["window"], sizes["input_size"], generator=torch.Generator().manual_seed(0))
    contents = torch.load(path, map_location="cpu", weights_only=True)
    return path.read_bytes(), contents, windows, module.predict_physical(windows)


def saved(contents) -> bytes:
    buffer = io.BytesIO()
    torch.save(contents, buffer)
    return buffer.getvalue()


def at(node, path):
    for key in path:
        node = node[key]
    return node


def content_paths(node, path=(), depth=4) -> list[tuple]:
    found = []
    if isinstance(node, dict) and depth:
        for key, value in node.items():
            found.append(path + (key,))
            if not isinstance(value, torch.Tensor):
                found.extend(content_paths(value, path + (key,), depth - 1))
    return found


@st.composite
def damaged_checkpoints(draw, data: bytes, contents: dict) -> tuple[bytes, str]:
    kind = draw(st.sampled_from(["truncate", "flip", "overwrite", "delete", "insert", "drop entry", "replace entry",
                                 "delete key", "set key", "delete key", "set key", "reshape tensor", "retype tensor",
                                 "drop normalizer", "foreign object", "replace whole"]))
    offset = draw(st.integers(0, len(data) - 1))
    if kind == "truncate":
        return data[:offset], f"truncated to {offset} bytes"
    if kind == "flip":
        flips = draw(st.lists(st.tuples(st.integers(0, len(data) - 1), st.integers(0, 7)), min_size=1, max_size=4))
        damaged = bytearray(data)
        for i, bit in flips:
            damaged[i] ^= 1 << bit
        return bytes(damaged), f"bits flipped (byte, bit) {flips}"
    if kind in ("overwrite", "delete", "insert"):
        run = draw(st.binary(min_size=1, max_size=64))
        if kind == "overwrite":
            return data[:offset] + run + data[offset + len(run):], f"{len(run)} bytes overwritten at {offset}"
        if kind == "delete":
            return data[:offset] + data[offset + len(run):], f"{len(run)} bytes deleted at {offset}"
        return data[:offset] + run + data[offset:], f"{len(run)} bytes inserted at {offset}"
    if kind in ("drop entry", "replace entry"):
        with zipfile.ZipFile(io.BytesIO(data)) as archive:
            entries = {info.filename: archive.read(info) for info in archive.infolist()}
        name = draw(st.sampled_from(sorted(entries)))
        if kind == "drop entry":
            del entries[name]
        else:
            entries[name] = draw(st.one_of(st.binary(max_size=64), st.just(entries[name][: len(entries[name]) // 2])))
        buffer = io.BytesIO()
        with zipfile.ZipFile(buffer, "w", zipfile.ZIP_STORED) as archive:
            for entry, content in entries.items():
                archive.writestr(entry, content)
        return buffer.getvalue(), f"zip entry {name} {'removed' if kind == 'drop entry' else 'replaced'}"
    contents = copy.deepcopy(contents)
    state = contents["state_dict"]
    if kind == "replace whole":
        whole = draw(st.one_of(PLAIN, st.just({"state_dict": {}}), st.just({"hyper_parameters": {}})))
        return saved(whole), f"a checkpoint of {whole!r:.80}"
    if kind in ("reshape tensor", "retype tensor"):
        name = draw(st.sampled_from(sorted(k for k, v in state.items() if isinstance(v, torch.Tensor))))
        if kind == "reshape tensor":
            shape = draw(st.lists(st.integers(0, 5), max_size=3))
            state[name] = torch.ones(shape)
        else:
            dtype = draw(st.sampled_from([torch.int64, torch.bool, torch.float16, torch.complex64, torch.uint8]))
            state[name] = state[name].to(dtype)
        return saved(contents), f"state_dict.{name} {kind[:-7]}d to {tuple(state[name].shape)} {state[name].dtype}"
    if kind == "drop normalizer":
        statistics = sorted(k for k in state if k.startswith("normalizer."))
        dropped = draw(st.lists(st.sampled_from(statistics), min_size=1, unique=True))
        for name in dropped:
            del state[name]
        return saved(contents), f"normalizer entries {dropped} removed"
    # A section first, so that the state_dict's few keys are not drowned by the config's many.
    section = draw(st.sampled_from([(), ("hyper_parameters", "run_info"), ("hyper_parameters", "run_info", "config"),
                                    ("state_dict",)]))
    path = section + draw(st.sampled_from(content_paths(at(contents, section), depth=4 - len(section))))
    parent = contents
    for key in path[:-1]:
        parent = parent[key]
    if kind == "delete key":
        del parent[path[-1]]
        return saved(contents), f"{'.'.join(map(str, path))} deleted"
    value = draw(st.sampled_from(FOREIGN)) if kind == "foreign object" else draw(PLAIN)
    parent[path[-1]] = value
    return saved(contents), f"{'.'.join(map(str, path))} set to {value!r:.80}"


def check_checkpoint(data: bytes, what: str, folder: Path, windows, original, outcomes: Counter) -> None:
    path = folder / "damaged.ckpt"
    path.write_bytes(data)
    label = f"checkpoint {what}"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        module = refused_or(lambda: load_checkpoint(path), path, label, outcomes, "load_checkpoint")
        if module is REFUSED:
            return
        try:
            prediction = module.predict_physical(windows)
        except Exception as err:  # noqa: BLE001
            raise AssertionError(f"{label}: loaded, but predicting raised {type(err).__name__}: {err}") from err
    assert prediction.shape == original.shape, f"{label}: predicted {tuple(prediction.shape)}, not {tuple(original.shape)}"
    same = torch.equal(prediction, original)
    outcomes["loaded, predicting as the original" if same else "loaded, predicting otherwise"] += 1


def run_checkpoint_fuzz(checkpoint, examples: int, folder: Path) -> Counter:
    data, contents, windows, original = checkpoint
    outcomes: Counter = Counter()

    @settings(max_examples=examples, deadline=None, derandomize=True, database=None, print_blob=False,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    @given(case=damaged_checkpoints(data, contents))
    def one(case):
        check_checkpoint(*case, folder, windows, original, outcomes)

    one()
    print(f"\n{sum(outcomes.values())} checkpoints: {dict(outcomes)}")
    return outcomes


def test_the_checkpoint_as_written_loads_and_predicts_as_trained(checkpoint, tmp_path):
    outcomes = Counter()
    check_checkpoint(checkpoint[0], "as written", tmp_path, checkpoint[2], checkpoint[3], outcomes)
    assert outcomes == {"loaded, predicting as the original": 1}


def test_damaged_checkpoints_are_refused_or_load_a_module_that_predicts(checkpoint, tmp_path):
    outcomes = run_checkpoint_fuzz(checkpoint, 100, tmp_path)
    assert outcomes["refused"] > 50 and outcomes["loaded, predicting as the original"] > 0


@pytest.mark.slow
def test_thousands_of_damaged_checkpoints(checkpoint, tmp_path):
    run_checkpoint_fuzz(checkpoint, 2000, tmp_path)


def test_normalizer_extra_state_that_is_not_a_dict_is_a_checkpoint_error(checkpoint, tmp_path):
    contents = copy.deepcopy(checkpoint[1])
    contents["state_dict"]["normalizer._extra_state"] = "not a dict"
    path = tmp_path / "extra_state.ckpt"
    path.write_bytes(saved(contents))
    with pytest.raises(FlexidError, match="extra_state"):
        load_checkpoint(path)


@pytest.mark.parametrize("where", ["model", "optim.optimizer.params", "data.derive"])
def test_a_checkpoint_config_cannot_run_a_callable_of_its_choosing(checkpoint, tmp_path, where):
    """Hydra's instantiate calls whatever a ``_target_`` names, past the safe loader: a config
    naming os.mkdir, at the top of a section or nested in one, is refused before anything runs."""
    contents = copy.deepcopy(checkpoint[1])
    ran = tmp_path / "the checkpoint ran os.mkdir"
    node = contents["hyper_parameters"]["run_info"]["config"]
    *parents, last = where.split(".")
    for key in parents:
        node = node[key]
    node[last] = {"_target_": "os.mkdir", "_args_": [str(ran)]}
    path = tmp_path / "target.ckpt"
    path.write_bytes(saved(contents))
    with pytest.raises(FlexidError, match=f"its config names {where}: 'os.mkdir', which flexid does not build"):
        load_checkpoint(path)
    assert not ran.exists()
    if where == "model":  # trusted (a user's own class is theirs to trust), it is called: the check is what stopped it
        with pytest.raises(FlexidError, match="does not rebuild a network"):
            load_checkpoint(path, trusted_targets=("os.mkdir",))
        assert ran.exists()
