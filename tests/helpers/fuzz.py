"""What the fuzz suites share: a damaged input is refused with a FlexidError naming it, or it
goes through; any other exception is what they exist to find."""
from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any, Callable

from flexid.errors import FlexidError

REFUSED = object()  # what refused_or() returns for a refused input


def refused_or(call: Callable[[], Any], named: Path, label: str, outcomes: Counter, what: str) -> Any:
    """``call()``'s result, or :data:`REFUSED` (counted in ``outcomes["refused"]``) where it raised
    a FlexidError, which must name ``named``; any other exception fails, saying it escaped ``what``."""
    try:
        return call()
    except FlexidError as err:
        assert str(named) in str(err), f"{label}: the error does not name the file: {err}"
        outcomes["refused"] += 1
        return REFUSED
    except Exception as err:  # noqa: BLE001 - what the fuzz suites are for
        raise AssertionError(f"{label}: {type(err).__name__} escaped {what}: {err}") from err
