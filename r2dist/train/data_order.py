"""Which samples a step uses: a pure function of (seed, stage, step).

No sampler state to checkpoint: a resumed run at step k draws exactly what the
uninterrupted run drew at step k, across epoch boundaries too.
"""

from __future__ import annotations

from collections.abc import Sequence
from zlib import crc32

import numpy as np


def _epoch_order(n: int, seed: int, stage: str, epoch: int) -> np.ndarray:
    rng = np.random.default_rng([seed, crc32(stage.encode()), epoch])
    return rng.permutation(n)


def step_ids(ids: Sequence[str], batch_size: int, seed: int, stage: str, step: int) -> list[str]:
    """The ``batch_size`` ids of ``step``: consecutive slices of per-epoch permutations."""
    n = len(ids)
    if n == 0:
        raise ValueError("no samples to draw from")
    start = step * batch_size
    out: list[str] = []
    while len(out) < batch_size:
        epoch, offset = divmod(start + len(out), n)
        order = _epoch_order(n, seed, stage, epoch)
        take = min(batch_size - len(out), n - offset)
        out.extend(ids[i] for i in order[offset : offset + take])
    return out


def step_seed(seed: int, stage: str, step: int) -> int:
    """The sampling seed of one rollout step."""
    return int(np.random.default_rng([seed, crc32(stage.encode()), step, 7]).integers(2**31))
