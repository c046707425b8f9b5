"""The fixed corpus of damaged logs and mappings in ``tests/data/corpus`` (the nastiest cases
of ``test_importer_fuzz``), replayed every run: each is refused with the FlexidError its
``cases.yaml`` entry names, or imported with the warning it names."""
from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml

from flexid import errors
from flexid.data.importer import import_to_file
from flexid.data.sortie import SortieWarning

CORPUS = Path(__file__).parent / "corpus"
CASES = yaml.safe_load((CORPUS / "cases.yaml").read_text())


def inputs(name: str, case: dict) -> tuple[Path, Path]:
    """The (log, mapping) a case imports: its own file in the role its suffix says."""
    log, mapping = CORPUS / case.get("log", "base.csv"), CORPUS / "mapping.yaml"
    if name.endswith(".yaml"):
        mapping = CORPUS / name
    elif "log" not in case:
        log = CORPUS / name
    return log, mapping


@pytest.mark.parametrize("name", sorted(CASES))
def test_damaged_corpus_file(name, tmp_path):
    case = CASES[name]
    log, mapping = inputs(name, case)
    out = tmp_path / "out.mcap"
    if "error" in case:
        with pytest.raises(getattr(errors, case["error"])) as info:
            import_to_file(log, mapping, out=out, rate_hz=case.get("rate_hz"))
        message = str(info.value)
        assert case["says"] in message and (str(log) in message or str(mapping) in message)
        assert not out.exists()
        return
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        _, sortie = import_to_file(log, mapping, out=out, rate_hz=case.get("rate_hz"))
    assert any(issubclass(w.category, SortieWarning) and case["warns"] in str(w.message) for w in caught)
    assert np.isfinite(sortie.frame.to_numpy()).all() and out.is_file()


def test_every_corpus_file_is_a_case():
    files = {p.name for p in CORPUS.iterdir()} - {"cases.yaml", "base.csv", "mapping.yaml"}
    assert files == {name for name in CASES if (CORPUS / name).exists()}
