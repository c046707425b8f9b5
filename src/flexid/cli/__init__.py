"""Thin entry points, one module per command (``flexid-train`` is :mod:`flexid.cli.train`): parse
the command line (Hydra or argparse), call the stage that does the work, and report a flexid
error on one line with exit code 2.

Reads the command line; hands on to the stages' entry functions.
"""
from __future__ import annotations

import functools
import sys

from flexid.errors import FlexidError


def exit_on_flexid_error(program: str):
    """A FlexidError is the user's input at fault: print it on one line and exit 2, no traceback.
    Hydra's ``instantiate`` wraps errors raised in constructors, so the cause chain is searched."""
    def decorate(fn):
        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            try:
                return fn(*args, **kwargs)
            except Exception as err:
                cause = err
                while cause is not None and not isinstance(cause, FlexidError):
                    cause = cause.__cause__
                if cause is None:
                    raise
                print(f"{program}: error: {cause}", file=sys.stderr)
                sys.exit(2)
        return wrapper
    return decorate
