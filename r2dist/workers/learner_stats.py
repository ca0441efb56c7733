"""What a learner step reports, as typed values: the controller reads fields, not keys.

They travel from every learner rank to the driver under Ray (plain dataclasses pickle).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, TypeVar

T = TypeVar("T", bound="StepStats")


@dataclass(frozen=True)
class StepStats:
    """One optimizer step, taken or skipped (a non-finite loss or gradient norm)."""

    lr: float
    grad_norm: float = math.nan  # nan when the step was skipped before its backward
    skipped: bool = False
    # perf/max_memory_{allocated,reserved}_gb/<phase> since the last phase; GPU only.
    memory_gb: Mapping[str, float] = field(default_factory=dict)

    @classmethod
    def of(cls: type[T], step: StepStats, **values: Any) -> T:
        """A stage's stats from the step's, with the stage's own ``values``."""
        base = {f.name: getattr(step, f.name) for f in dataclasses.fields(StepStats)}
        return cls(**{**base, **values})


@dataclass(frozen=True)
class SFTStats(StepStats):
    loss: float = math.nan
    tokens: int = 0  # response tokens of the whole batch, every rank


@dataclass(frozen=True)
class GRPOStats(StepStats):
    """Token-weighted means over the whole batch (all ranks) of the last iteration."""

    loss: float = math.nan
    pg_loss: float = math.nan
    clipfrac: float = 0.0
    ratio_mean: float = math.nan
    entropy: float = math.nan
    kl: float | None = None  # None without a reference model
    behaviour_weight: float | None = None  # stale batches only (algorithm.max_staleness > 0)
