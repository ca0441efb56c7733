"""Load the reward function of a run: the built-in physics reward or a user's ``module:function``.

A reward function takes the batch of responses and their samples, row for
row, and returns a RewardBatch (its ``terms`` are logged as ``reward/<name>/mean``
and in per-sample rows) or a [B] array of total rewards::

    def my_reward(responses: Sequence[str], samples: Sequence[Sample]) -> RewardBatch | np.ndarray

A recipe names it with ``reward.custom: "my_pkg.rewards:my_reward"``; the
module must be importable where the reward workers run. An array is taken
as the total reward (``r_acc`` = total, no terms; ``format`` and ``valid``
are filled in by r2dist's parser so logs stay comparable). The result is
checked: a wrong length or a non-finite reward is an error naming the
function, because a NaN reward silently poisons every advantage in its group.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from r2dist.config import RewardConfig
from r2dist.data.schema import Sample
from r2dist.driving.answer import parse_responses
from r2dist.driving.kinematics import NUM_WAYPOINTS
from r2dist.rewards.batch import RewardBatch
from r2dist.rewards.physics import check_reward_config, score_batch

RewardFn = Callable[[Sequence[str], Sequence[Sample]], RewardBatch]


def targets_of(samples: Sequence[Sample]) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth waypoints [B, 6, 2] and current speeds v_0 [B] of ``samples``."""
    if not samples:
        return np.zeros((0, NUM_WAYPOINTS, 2)), np.zeros(0)
    targets = np.stack([np.asarray(s.future, dtype=np.float64) for s in samples])
    return targets, np.array([s.speed for s in samples], dtype=np.float64)


def _check_lengths(responses: Sequence[str], samples: Sequence[Sample]) -> None:
    if len(responses) != len(samples):
        raise ValueError(f"got {len(responses)} responses for {len(samples)} samples")


class PhysicsReward:
    """The built-in reward (docs/method.md §4) under one RewardConfig."""

    def __init__(self, cfg: RewardConfig) -> None:
        check_reward_config(cfg)
        self.cfg = cfg

    def __call__(self, responses: Sequence[str], samples: Sequence[Sample]) -> RewardBatch:
        _check_lengths(responses, samples)
        targets, v0 = targets_of(samples)
        return score_batch(responses, targets, v0, self.cfg)


def import_function(spec: str) -> Callable[..., Any]:
    """Import ``"module:function"``; ValueError naming ``spec`` on any failure."""
    module_name, sep, attr = spec.partition(":")
    if not sep or not module_name or not attr:
        raise ValueError(f"reward.custom={spec!r}: expected 'module:function'")
    try:
        module = importlib.import_module(module_name)
    except Exception as e:  # an import error or an error raised by the module itself
        raise ValueError(f"reward.custom={spec!r}: cannot import {module_name!r}: {e}") from e
    fn: Any = module
    for part in attr.split("."):
        if not hasattr(fn, part):
            raise ValueError(f"reward.custom={spec!r}: {module_name!r} has no attribute {attr!r}")
        fn = getattr(fn, part)
    if not callable(fn):
        raise ValueError(f"reward.custom={spec!r}: {attr!r} is not callable")
    return fn


def as_reward_batch(out: Any, responses: Sequence[str], name: str) -> RewardBatch:
    """Check a user reward's output and wrap a [B] array into a RewardBatch."""
    n = len(responses)
    if isinstance(out, RewardBatch):
        if len(out) != n:
            raise ValueError(f"reward {name}: returned {len(out)} rows for {n} responses")
        reward = out.reward
    else:
        try:
            reward = np.asarray(out, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise ValueError(f"reward {name}: expected a RewardBatch or [B] array: {e}") from e
        if reward.shape != (n,):
            raise ValueError(f"reward {name}: expected shape [{n}], got {list(reward.shape)}")
    bad = np.flatnonzero(~np.isfinite(reward))
    if bad.size:
        raise ValueError(f"reward {name}: non-finite reward at rows {bad[:5].tolist()}")
    if isinstance(out, RewardBatch):
        return out
    _, valid, strict = parse_responses(responses)
    return RewardBatch.from_totals(reward, strict.astype(np.float64), valid)


class CustomReward:
    """A user reward named ``module:function``; pickles by name (Ray workers re-import it)."""

    def __init__(self, spec: str) -> None:
        self.spec = spec
        self.fn = import_function(spec)

    def __call__(self, responses: Sequence[str], samples: Sequence[Sample]) -> RewardBatch:
        _check_lengths(responses, samples)
        return as_reward_batch(self.fn(responses, samples), responses, self.spec)

    def __getstate__(self) -> dict[str, str]:
        return {"spec": self.spec}

    def __setstate__(self, state: dict[str, str]) -> None:
        self.__init__(state["spec"])


def load_reward_fn(cfg: RewardConfig) -> RewardFn:
    """The reward function of a run: ``cfg.custom`` if set, else the physics reward."""
    if cfg.custom:
        return CustomReward(cfg.custom)
    return PhysicsReward(cfg)
