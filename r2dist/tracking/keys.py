"""Metric names, in one place so the trainer, the charts and the tests agree.

Families follow verl's (``actor/*``, ``timing_s/*``, ``perf/*``); the reward
names come from the step's RewardBatch (its scores and whatever terms the reward
function gives, docs/method.md §4), so they are not listed here.
"""

from __future__ import annotations

import numbers
from collections.abc import Mapping
from typing import Any

# GRPO policy update.
ACTOR_PG_LOSS = "actor/pg_loss"
ACTOR_KL = "actor/kl"
ACTOR_CLIPFRAC = "actor/clipfrac"
ACTOR_ENTROPY = "actor/entropy"
ACTOR_GRAD_NORM = "actor/grad_norm"
ACTOR_LR = "actor/lr"
ACTOR_SKIPPED_NONFINITE = "actor/skipped_nonfinite"  # steps skipped for a non-finite loss, so far

# SFT (ours: the issue names no family for stage 1).
SFT_LOSS = "sft/loss"
SFT_GRAD_NORM = "sft/grad_norm"
SFT_LR = "sft/lr"

# Rewards of the sampled responses.
REWARD_VALID_RATE = "reward/valid_rate"  # answers whose lenient parse succeeded
REWARD_GROUP_STD = "reward/group_std/mean"  # mean over groups of the std of r within a group
REWARD_FRAC_ZERO_STD = "reward/frac_zero_std"  # groups whose rewards are all equal (no signal)
REWARD_FAILED_CHUNKS = "reward/failed_chunks"  # reward calls that timed out or raised, so far

RESPONSE_LENGTH_MEAN = "response_length/mean"
RESPONSE_LENGTH_MAX = "response_length/max"
RESPONSE_LENGTH_CLIP_RATIO = "response_length/clip_ratio"  # responses cut at max_new_tokens

# Wall time of each phase of one GRPO step (the controller's named calls). rollout is
# the workers' generation time. The two waits are named <who>_waits_for_<whom>:
# learner_waits_for_rollout is the learner's wait for its batch, and
# rollout_waits_for_learner the rollout workers' idle time in the step.
TIMING_PHASES = (
    "rollout",
    "learner_waits_for_rollout",
    "rollout_waits_for_learner",
    "reward",
    "ref",
    "update",
    "sync",
    "step",
)

# Asynchronous actor-learner (algorithm.max_staleness; docs/ray.md).
# Staleness of a response: the learner's version minus the version that sampled it.
ASYNC_STALENESS_MEAN = "async/staleness_mean"  # mean over the step's responses
ASYNC_STALENESS_MAX = "async/staleness_max"  # the stalest response of the step
ASYNC_DROPPED_BATCHES = "async/dropped_batches"  # too stale to train on, so far
ASYNC_ROLLOUT_IDLE = "async/rollout_idle_ratio"  # rollout_waits_for_learner / step
ASYNC_LEARNER_IDLE = "async/learner_idle_ratio"  # 1 - (ref + update) / step
ACTOR_BEHAVIOUR_WEIGHT = "actor/behaviour_weight"  # mean pi_prox / pi_behaviour (stale batches)

PERF_TOKENS_PER_S = "perf/tokens_per_s"
# Peak GPU memory of a learner phase (sft, old, ref, update), in GiB: ``of_phase``.
PERF_MAX_MEMORY_ALLOCATED_GB = "perf/max_memory_allocated_gb"
PERF_MAX_MEMORY_RESERVED_GB = "perf/max_memory_reserved_gb"

# Evaluation records are ``flatten_eval`` of metrics.json; the names read back by name:
EVAL_VALID_RATE = "eval/valid_rate"  # in every evaluation's record (its L2 only with valid answers)

# Media.
SAMPLES_TABLE = "samples/responses"
BEV_PLOTS = "eval/bev"


def reward_mean(name: str) -> str:
    """``reward/<name>/mean`` for a score or term of a RewardBatch (an identifier)."""
    if not name.isidentifier():
        raise KeyError(f"reward name {name!r} is not an identifier")
    return f"reward/{name}/mean"


def timing(phase: str) -> str:
    """``timing_s/<phase>`` for a phase of ``TIMING_PHASES``."""
    if phase not in TIMING_PHASES:
        raise KeyError(f"unknown timing phase '{phase}'; known: {', '.join(TIMING_PHASES)}")
    return f"timing_s/{phase}"


def of_phase(key: str, phase: str) -> str:
    """``<key>/<phase>`` for a per-phase figure, e.g. ``perf/max_memory_allocated_gb/update``."""
    if not phase.isidentifier():
        raise KeyError(f"phase name {phase!r} is not an identifier")
    return f"{key}/{phase}"


def eval_key(protocol: str, name: str, prefix: str = "eval") -> str:
    """``eval/<protocol>/<name>``, e.g. ``eval/stp3/l2_avg``."""
    return f"{prefix}/{protocol}/{name}"


def flatten_eval(metrics: Mapping[str, Any], prefix: str = "eval") -> dict[str, float]:
    """An evaluation metrics dict as flat ``prefix/a/b`` scalars.

    Nested mappings become path segments; None (a figure that could not be
    computed, e.g. no valid answers) and non-numeric values (names, lists) are
    skipped, since a chart can only draw numbers.
    """
    flat: dict[str, float] = {}
    for key, value in metrics.items():
        name = f"{prefix}/{key}"
        if isinstance(value, Mapping):
            flat.update(flatten_eval(value, name))
        elif isinstance(value, numbers.Real):
            flat[name] = float(value)
    return flat
