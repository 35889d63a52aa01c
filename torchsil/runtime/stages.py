"""The one stage timer: wall-clock seconds of named stages, for training (report.json) and tracking (its summary).

>>> timer = StageTimer()
>>> with timer.stage("nothing"):
...     pass
>>> list(timer.times)
['nothing']
>>> str(timer).startswith("nothing 0.0 s")
True
"""
from __future__ import annotations

import time
from contextlib import contextmanager
from typing import Callable, Iterator

__all__ = ["StageTimer"]


class StageTimer:
    """Wall-clock seconds of named stages (rounded to milliseconds), and of everything since the timer was made.

    Args:
        announce: called with a stage's name as it starts (e.g. a progress line); ``None``: silent.

    A stage entered again adds to its time. ``str(timer)`` reads ``input 3.1 s, track 2.0 s``.
    """

    def __init__(self, announce: Callable[[str], None] | None = None):
        if announce is not None and not callable(announce):
            raise TypeError(f"'announce' must be a callable or None, got {type(announce).__name__} instead")
        self.times: dict[str, float] = {}
        self.announce = announce
        self._t0 = time.perf_counter()

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Time the ``with`` block as stage ``name`` (recorded even when the block raises)."""
        t = time.perf_counter()
        if self.announce is not None:
            self.announce(name)
        try:
            yield
        finally:
            self.times[name] = round(self.times.get(name, 0.0) + time.perf_counter() - t, 3)

    def total(self) -> float:
        """Seconds since the timer was made."""
        return round(time.perf_counter() - self._t0, 3)

    def __str__(self) -> str:
        return ", ".join(f"{k} {v:.1f} s" for k, v in self.times.items())
