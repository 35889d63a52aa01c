"""Helpers the CLI tests share: the one-line error every user mistake must give."""
from __future__ import annotations


def one_line_error(rc: int, err: str, command: str, *needles: str) -> str:
    """``err`` is one line ``torchsil <command>: error: ...`` holding every needle, and ``rc`` is 2; returns it."""
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc == 2 and len(lines) == 1 and lines[0].startswith(f"torchsil {command}: error:"), (rc, err)
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]
