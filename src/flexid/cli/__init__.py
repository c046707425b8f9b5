"""Thin entry points: parse the command line, call the package, report flexid errors plainly."""
from __future__ import annotations

import functools
import sys

from flexid.errors import FlexidError


def exit_on_flexid_error(program: str):
    """A FlexidError is the user's input at fault: print it on one line and exit 2, no traceback."""
    def decorate(fn):
        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            try:
                return fn(*args, **kwargs)
            except FlexidError as err:
                print(f"{program}: error: {err}", file=sys.stderr)
                sys.exit(2)
        return wrapper
    return decorate
