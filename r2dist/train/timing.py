"""Wall time of the named phases of one step (``timing_s/*``)."""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager

from r2dist.tracking import keys


class PhaseTimer:
    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    @contextmanager
    def __call__(self, phase: str) -> Iterator[None]:
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[phase] = self.seconds.get(phase, 0.0) + time.perf_counter() - start

    def as_metrics(self) -> dict[str, float]:
        return {keys.timing(k): v for k, v in self.seconds.items()}
