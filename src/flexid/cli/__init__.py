"""Thin entry points, one module per command (``flexid-train`` is :mod:`flexid.cli.train`): parse
the command line (Hydra or argparse), call the stage that does the work, and report a flexid
error on one line with exit code 2.

Reads the command line; hands on to the stages' entry functions.
"""
from __future__ import annotations

import errno
import functools
import sys

from flexid.errors import FlexidError


# A full disk is the user's to fix as much as a bad setting: flexid's writes name the file and
# leave the previous one in place (flexid.atomic), so one line says all there is to say.
DISK_FULL = (errno.ENOSPC, errno.EDQUOT)


def _users_to_fix(error: BaseException) -> bool:
    return isinstance(error, FlexidError) or (isinstance(error, OSError) and error.errno in DISK_FULL)


def exit_on_flexid_error(program: str):
    """A FlexidError is the user's input at fault, a full disk the user's machine: print it on one
    line and exit 2, no traceback. Hydra's ``instantiate`` wraps errors raised in constructors,
    so the cause chain is searched."""
    def decorate(fn):
        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            try:
                return fn(*args, **kwargs)
            except Exception as err:
                cause = err
                while cause is not None and not _users_to_fix(cause):
                    cause = cause.__cause__
                if cause is None:
                    raise
                print(f"{program}: error: {cause}", file=sys.stderr)
                sys.exit(2)
        return wrapper
    return decorate
