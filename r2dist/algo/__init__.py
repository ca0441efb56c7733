"""GRPO and SFT math, pure torch: advantages, KL estimators, losses, aggregation.

Recipe strings pick entries of the registries (STD_MODES, KL_ESTIMATORS,
AGG_MODES); an unknown name is a ValueError that lists the valid ones.
"""

from r2dist.algo.advantages import STD_MODES, group_advantages, group_stats
from r2dist.algo.aggregate import AGG_MODES, aggregate, count_normalizers
from r2dist.algo.grpo_loss import check_algorithm_config, grpo_loss
from r2dist.algo.kl import KL_ESTIMATORS, MAX_LOG_RATIO, kl_penalty
from r2dist.algo.logprobs import (
    chunked_entropy,
    chunked_logprobs,
    entropy_from_logits,
    token_logprobs,
)
from r2dist.algo.lookup import select
from r2dist.algo.sft_loss import sft_loss

__all__ = [
    "AGG_MODES",
    "KL_ESTIMATORS",
    "MAX_LOG_RATIO",
    "STD_MODES",
    "aggregate",
    "check_algorithm_config",
    "chunked_entropy",
    "chunked_logprobs",
    "count_normalizers",
    "entropy_from_logits",
    "grpo_loss",
    "group_advantages",
    "group_stats",
    "kl_penalty",
    "select",
    "sft_loss",
    "token_logprobs",
]
