"""One console progress bar per stage: step, the latest figures and the time left.

A thin layer over tqdm so training loops pass figures as keywords
(``bar.update(reward=0.41, loss=0.03)``) and never format them. tqdm's ETA
counts from ``initial``, so a resumed stage shows an honest time left.
"""

from __future__ import annotations

import sys
from types import TracebackType
from typing import Any

from tqdm import tqdm

_FORMAT = "{desc} {n_fmt}/{total_fmt} |{bar}| {elapsed}<{remaining}{postfix}"


def _short(value: Any) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


class StageProgress:
    """A tqdm bar for one stage; use as a context manager or call ``close``."""

    def __init__(self, stage: str, total: int, initial: int = 0, enabled: bool = True) -> None:
        # Redraw rarely when stderr is a log file, not a terminal (Ray job logs).
        interactive = sys.stderr.isatty()
        self._bar = tqdm(
            total=total,
            initial=initial,
            desc=stage,
            unit="step",
            bar_format=_FORMAT,
            disable=not enabled,
            dynamic_ncols=True,
            mininterval=0.1 if interactive else 30.0,
        )

    @property
    def n(self) -> int:
        """Steps done, ``initial`` included."""
        return int(self._bar.n)

    def update(self, n: int = 1, **postfix: Any) -> None:
        """Advance ``n`` steps; keywords (reward=..., loss=...) replace the shown figures."""
        if postfix:
            self._bar.set_postfix({k: _short(v) for k, v in postfix.items()}, refresh=False)
        self._bar.update(n)

    def write(self, message: str) -> None:
        """Print a line above the bar without breaking it (warnings, eval results)."""
        self._bar.write(message, file=sys.stderr)

    def close(self) -> None:
        self._bar.close()

    def __enter__(self) -> StageProgress:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def stage_progress(stage: str, total: int, initial: int = 0, enabled: bool = True) -> StageProgress:
    """The bar of one stage (``sft``, ``grpo``, ``eval/sft`` ...), starting at ``initial``."""
    return StageProgress(stage, total, initial=initial, enabled=enabled)
