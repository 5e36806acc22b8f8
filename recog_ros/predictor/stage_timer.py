"""Milliseconds of each named stage of one tick, for ``/diagnostics`` and the bench."""
from __future__ import annotations

from contextlib import contextmanager
import time


class StageTimer:
    """Milliseconds per named stage of one tick, and the total."""

    def __init__(self):
        self.ms: dict[str, float] = {}
        self._start = time.perf_counter()

    @contextmanager
    def stage(self, name: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.ms[f"{name}_ms"] = (time.perf_counter() - t0) * 1e3

    def finish(self) -> dict[str, float]:
        self.ms["total_ms"] = (time.perf_counter() - self._start) * 1e3
        return self.ms
