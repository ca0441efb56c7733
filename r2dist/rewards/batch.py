"""RewardBatch: the rewards of a batch of responses with their full breakdown.

The GRPO controller uses ``reward``; the rest is for logging (``rows`` for a
wandb table, ``means`` for scalars) and for evaluation. Arrays are [B]
float64 except ``valid`` [B] bool (the lenient parse succeeded).
Invalid rows hold 0.0 in the accuracy terms and the penalty: an invalid
answer has no terms, and NaN would poison any sum it reaches.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np

SCORE_FIELDS = ("reward", "format", "r_acc", "r_pos", "r_ste", "r_vel", "r_tem", "penalty")
TERM_FIELDS = ("r_pos", "r_ste", "r_vel", "r_tem", "penalty")  # defined for valid rows only


@dataclass(frozen=True)
class RewardBatch:
    """Per-response rewards: ``reward = r_acc + format`` (format only if enabled)."""

    reward: np.ndarray
    format: np.ndarray
    r_acc: np.ndarray
    r_pos: np.ndarray
    r_ste: np.ndarray
    r_vel: np.ndarray
    r_tem: np.ndarray
    penalty: np.ndarray
    valid: np.ndarray

    def __post_init__(self) -> None:
        n = np.shape(self.reward)[0] if np.ndim(self.reward) == 1 else -1
        for f in fields(self):
            dtype = bool if f.name == "valid" else np.float64
            arr = np.asarray(getattr(self, f.name), dtype=dtype)
            if arr.ndim != 1 or arr.shape[0] != n:
                raise ValueError(
                    f"RewardBatch.{f.name}: expected shape [{n}], got {list(arr.shape)}"
                )
            object.__setattr__(self, f.name, arr)

    def __len__(self) -> int:
        return int(self.reward.shape[0])

    @classmethod
    def from_totals(cls, reward: np.ndarray, format: np.ndarray, valid: np.ndarray) -> RewardBatch:
        """A batch known only by its totals (a user reward returning [B] rewards).

        ``r_acc`` is the total; terms and penalty are 0.
        """
        reward = np.asarray(reward, dtype=np.float64)
        zero = np.zeros_like(reward)
        return cls(reward, format, reward, zero, zero, zero, zero, zero, valid)

    @classmethod
    def concat(cls, batches: Sequence[RewardBatch]) -> RewardBatch:
        """Rows of ``batches`` in order (an empty sequence gives an empty batch)."""
        names = [f.name for f in fields(cls)]
        if not batches:
            return cls(
                **{k: np.zeros(0, dtype=bool if k == "valid" else np.float64) for k in names}
            )
        return cls(**{k: np.concatenate([getattr(b, k) for b in batches]) for k in names})

    def subset(self, index: np.ndarray) -> RewardBatch:
        """The rows picked by a bool mask or an index array."""
        return RewardBatch(**{f.name: getattr(self, f.name)[index] for f in fields(self)})

    def rows(self) -> list[dict[str, float | bool | None]]:
        """One dict per response; terms and penalty are None where the answer is invalid."""
        cols = {k: getattr(self, k).tolist() for k in SCORE_FIELDS}
        out = []
        for i, ok in enumerate(self.valid.tolist()):
            row: dict[str, float | bool | None] = {"valid": ok}
            for k in SCORE_FIELDS:
                row[k] = cols[k][i] if ok or k not in TERM_FIELDS else None
            out.append(row)
        return out

    def means(self) -> dict[str, float]:
        """Means for logging: ``total`` (reward), ``format``, ``r_acc`` over all rows;
        the terms and ``penalty`` over valid rows; ``valid_rate``. 0.0 where no row counts."""
        n, n_valid = len(self), int(self.valid.sum())
        out = {
            "total": float(self.reward.mean()) if n else 0.0,
            "format": float(self.format.mean()) if n else 0.0,
            "r_acc": float(self.r_acc.mean()) if n else 0.0,
        }
        for k in TERM_FIELDS:
            out[k] = float(getattr(self, k)[self.valid].mean()) if n_valid else 0.0
        out["valid_rate"] = n_valid / n if n else 0.0
        return out
