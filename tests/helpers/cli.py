"""Running a command's own ``main()`` in process, as its console script would."""
from __future__ import annotations

import sys

import pytest


def one_line_error(main, argv: list[str], monkeypatch, capsys) -> str:
    """Run ``main()`` with ``sys.argv = argv``; it must exit 2 with exactly one
    ``<command>: error: …`` line on stderr (any other exception, a traceback from the command
    line, escapes ``pytest.raises``). Returns that line."""
    monkeypatch.setattr(sys, "argv", argv)
    with pytest.raises(SystemExit) as exit_info:
        main()
    stderr = capsys.readouterr().err
    assert exit_info.value.code == 2, stderr
    errors = [line for line in stderr.splitlines() if line.startswith(f"{argv[0]}: error: ")]
    assert len(errors) == 1, stderr
    return errors[0]
