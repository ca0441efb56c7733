"""Format + physics-grounded accuracy rewards (docs/method.md §4) and the reward loader."""

from r2dist.rewards.batch import RewardBatch
from r2dist.rewards.loader import RewardFn, load_reward_fn
from r2dist.rewards.physics import (
    check_reward_config,
    combine_terms,
    score_batch,
    score_trajectories,
)

__all__ = [
    "RewardBatch",
    "RewardFn",
    "check_reward_config",
    "load_reward_fn",
    "score_batch",
    "score_trajectories",
    "combine_terms",
]
