"""RewardBatch: the rewards of a batch of responses with their full breakdown.

The GRPO controller uses ``reward`` (logged as ``total``); the rest is for
logging (``rows`` for a wandb table and per_sample.jsonl, ``means`` for
scalars) and for evaluation. Arrays are [B] float64 except ``valid`` [B] bool
(the lenient parse succeeded). ``terms`` holds whatever named breakdown the
reward function gives (the physics reward: its accuracy terms and ``penalty``);
they are defined on valid rows only, and invalid rows hold 0.0 there: an
invalid answer has no terms, and NaN would poison any sum it reaches. Every
list of logged reward names is derived from a batch, so a custom reward's own
terms are logged like the built-in ones.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

TOTAL = "total"  # the name of ``reward`` in rows, means, metric keys and metrics.json
SCORES = (TOTAL, "format", "r_acc")  # defined on every row
# Names a term may not take: the scores, the row flag and the evaluation's row fields.
RESERVED = frozenset({*SCORES, "reward", "valid", "valid_rate", "id", "l2", "collision"})


def _column(name: str, values: np.ndarray, dtype: type, n: int) -> np.ndarray:
    arr = np.asarray(values, dtype=dtype)
    if arr.ndim != 1 or arr.shape[0] != n:
        raise ValueError(f"RewardBatch.{name}: expected shape [{n}], got {list(arr.shape)}")
    return arr


@dataclass(frozen=True)
class RewardBatch:
    """Per-response rewards: ``reward = r_acc + format`` for the physics reward."""

    reward: np.ndarray
    format: np.ndarray
    r_acc: np.ndarray
    valid: np.ndarray
    terms: Mapping[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = np.shape(self.reward)[0] if np.ndim(self.reward) == 1 else -1
        for name in ("reward", "format", "r_acc"):
            object.__setattr__(self, name, _column(name, getattr(self, name), np.float64, n))
        object.__setattr__(self, "valid", _column("valid", self.valid, bool, n))
        terms = {}
        for name, values in self.terms.items():
            if not isinstance(name, str) or not name.isidentifier() or name in RESERVED:
                raise ValueError(
                    f"RewardBatch.terms: {name!r} is not a term name (an identifier other than "
                    f"{', '.join(sorted(RESERVED))})"
                )
            terms[name] = _column(f"terms[{name!r}]", values, np.float64, n)
        object.__setattr__(self, "terms", terms)

    def __len__(self) -> int:
        return int(self.reward.shape[0])

    @classmethod
    def from_totals(cls, reward: np.ndarray, format: np.ndarray, valid: np.ndarray) -> RewardBatch:
        """A batch known only by its totals (a user reward returning [B] rewards): ``r_acc`` is
        the total, no terms."""
        reward = np.asarray(reward, dtype=np.float64)
        return cls(reward, format, reward, valid)

    @classmethod
    def concat(cls, batches: Sequence[RewardBatch]) -> RewardBatch:
        """Rows of ``batches`` in order (an empty sequence gives an empty batch).

        A batch without a term the others have (a chunk scored as the floor) holds 0.0
        there, which is allowed only when none of its rows is valid.
        """
        if not batches:
            return cls(np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0, dtype=bool))
        names = list(dict.fromkeys(name for b in batches for name in b.terms))
        for b in batches:
            missing = [k for k in names if k not in b.terms]
            if missing and b.valid.any():
                raise ValueError(f"RewardBatch.concat: a batch with valid rows lacks {missing}")
        terms = {
            k: np.concatenate([b.terms.get(k, np.zeros(len(b))) for b in batches]) for k in names
        }
        return cls(
            *(
                np.concatenate([getattr(b, k) for b in batches])
                for k in ("reward", "format", "r_acc", "valid")
            ),
            terms=terms,
        )

    def subset(self, index: np.ndarray) -> RewardBatch:
        """The rows picked by a bool mask or an index array."""
        return RewardBatch(
            self.reward[index],
            self.format[index],
            self.r_acc[index],
            self.valid[index],
            {k: v[index] for k, v in self.terms.items()},
        )

    def rows(self) -> list[dict[str, float | bool | None]]:
        """One dict per response: ``valid``, the scores, then the terms (None where invalid)."""
        scores = {
            TOTAL: self.reward.tolist(),
            "format": self.format.tolist(),
            "r_acc": self.r_acc.tolist(),
        }
        terms = {k: v.tolist() for k, v in self.terms.items()}
        out = []
        for i, ok in enumerate(self.valid.tolist()):
            row: dict[str, float | bool | None] = {"valid": ok}
            row.update({k: v[i] for k, v in scores.items()})
            row.update({k: v[i] if ok else None for k, v in terms.items()})
            out.append(row)
        return out

    def means(self) -> dict[str, float]:
        """Means for logging: the scores over all rows, the terms over valid rows, and
        ``valid_rate``; 0.0 where no row counts."""
        n, n_valid = len(self), int(self.valid.sum())
        out = {
            TOTAL: float(self.reward.mean()) if n else 0.0,
            "format": float(self.format.mean()) if n else 0.0,
            "r_acc": float(self.r_acc.mean()) if n else 0.0,
        }
        for k, v in self.terms.items():
            out[k] = float(v[self.valid].mean()) if n_valid else 0.0
        out["valid_rate"] = n_valid / n if n else 0.0
        return out
