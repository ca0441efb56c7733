"""A reward that varies with any response, so that a random tiny model's GRPO steps have
non-zero advantages (imported by name as ``reward.custom``, also by Ray actors)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from r2dist.data.schema import Sample


def length_mod_seven(responses: Sequence[str], samples: Sequence[Sample]) -> np.ndarray:
    return np.array([len(r) % 7 for r in responses], dtype=np.float64)
