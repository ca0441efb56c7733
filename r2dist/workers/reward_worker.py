"""The reward worker: scores responses against their samples, on CPU."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

from r2dist.config import Config
from r2dist.rewards.loader import load_reward_fn
from r2dist.tracking import keys
from r2dist.workers.sample_store import SampleStore


class RewardWorker:
    """Holds the datasets (no model, no processor) and the recipe's reward function."""

    def __init__(self, cfg: Config, splits: Mapping[str, str | Path]):
        self.store = SampleStore(splits, cfg.data)
        self.reward_fn = load_reward_fn(cfg.reward)

    def score(self, split: str, ids: Sequence[str], responses: Sequence[str]):
        """A RewardBatch for ``responses[i]`` answering sample ``ids[i]``."""
        return self.reward_fn(list(responses), self.store.samples(split, ids))

    def metrics(self) -> dict[str, float]:
        """Counters for the step's log: in-process scoring never fails a chunk."""
        return {keys.REWARD_FAILED_CHUNKS: 0.0}
