"""Planning evaluation of predictions against samples: the one code path for
``tools/evaluate.py`` and the training loop's periodic evaluation (docs/method.md §5).

A prediction is a model response (``str``: rewards computed, waypoints read
leniently), a trajectory (array-like [6, 2]: valid when finite with
|v| <= 1000 m, format counted as 1) or ``None`` (no prediction: invalid).
Invalid answers are counted, never dropped silently: L2, collision and
feasibility are over valid answers with ``valid_rate`` beside them, and a
figure with no valid answer behind it is ``None`` (JSON null), not NaN.
``drop_invalid_like_released`` reproduces the authors' released script,
which removes unparseable answers from every figure; the count removed is
still reported under ``options.num_dropped``.
The reward block is the built-in physics reward under ``reward_cfg`` (a
``reward.custom`` training reward is not a metric and is not used here).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from r2dist.config import RewardConfig
from r2dist.data.schema import Sample
from r2dist.driving.answer import MAX_ABS, parse_responses
from r2dist.driving.feasibility import CHECKS, FeasibilityLimits, violations
from r2dist.driving.kinematics import NUM_WAYPOINTS
from r2dist.driving.metrics import (
    COLLISION_PROTOCOLS,
    HORIZONS,
    AgentBoxes,
    check_protocols,
    collision_by_protocol,
    collision_flags,
    l2_by_protocol,
    l2_errors,
)
from r2dist.driving.vehicle import EgoBox, dataset_ego_box
from r2dist.rewards.batch import SCORES, RewardBatch
from r2dist.rewards.loader import targets_of
from r2dist.rewards.physics import score_trajectories

Prediction = str | np.ndarray | Sequence[Sequence[float]] | None


@dataclass
class EvalResult:
    """``metrics`` (the metrics.json / summary.json form), one ``per_sample`` row per
    sample, and the evaluated ``trajectories`` [B, 6, 2] (NaN rows where invalid)."""

    metrics: dict[str, Any]
    per_sample: list[dict[str, Any]]
    trajectories: np.ndarray


def predictions_to_trajectories(
    predictions: Sequence[Prediction],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``traj`` [B, 6, 2] (NaN where invalid), ``valid`` [B], ``format`` [B] bool."""
    b = len(predictions)
    traj = np.full((b, NUM_WAYPOINTS, 2), np.nan)
    valid = np.zeros(b, dtype=bool)
    fmt = np.zeros(b, dtype=bool)
    text_rows = [i for i, p in enumerate(predictions) if isinstance(p, str)]
    if text_rows:
        t, v, f = parse_responses([predictions[i] for i in text_rows])
        traj[text_rows], valid[text_rows], fmt[text_rows] = t, v, f
    for i, p in enumerate(predictions):
        if p is None or isinstance(p, str):
            continue
        arr = np.asarray(p, dtype=np.float64)
        if arr.shape != (NUM_WAYPOINTS, 2):
            raise ValueError(f"prediction {i}: expected a [6, 2] trajectory, got {list(arr.shape)}")
        if (np.abs(arr) <= MAX_ABS).all():
            traj[i], valid[i], fmt[i] = arr, True, True
    return traj, valid, fmt


def _mean_or_none(values: np.ndarray, scale: float = 1.0) -> np.ndarray | None:
    return scale * values.mean(axis=0) if len(values) else None


def _reward_means(rewards: RewardBatch, n_valid: int) -> dict[str, float | None]:
    """Means of the counted rows; the terms (defined on valid rows only) None without any."""
    means = rewards.means()
    del means["valid_rate"]  # reported beside the reward block, over the counted rows
    if not len(rewards):
        return dict.fromkeys(means)
    return {k: v if n_valid or k in SCORES else None for k, v in means.items()}


def _protocol_blocks(
    protocols: Sequence[str], step_l2: np.ndarray | None, step_col: np.ndarray | None
) -> dict[str, dict[str, float | None]]:
    blocks: dict[str, dict[str, float | None]] = {}
    for p in protocols:
        l2_keys = [f"l2_{h}" for h, _ in HORIZONS] + ["l2_avg"]
        block: dict[str, float | None] = (
            dict(l2_by_protocol(step_l2, p)) if step_l2 is not None else dict.fromkeys(l2_keys)
        )
        if p in COLLISION_PROTOCOLS:
            col_keys = [f"collision_{h}" for h, _ in HORIZONS] + ["collision_avg"]
            block.update(
                collision_by_protocol(step_col, p)
                if step_col is not None
                else dict.fromkeys(col_keys)
            )
        blocks[p] = block
    return blocks


def _per_sample(
    samples: Sequence[Sample], rewards: RewardBatch, errors: np.ndarray, collide: np.ndarray
) -> list[dict[str, Any]]:
    """The per_sample.jsonl rows; L2 and collision flags are None for invalid answers."""
    rows = []
    for i, (s, row) in enumerate(zip(samples, rewards.rows(), strict=True)):
        out: dict[str, Any] = {"id": s.id, **row}
        out["l2"] = errors[i].tolist() if row["valid"] else None
        out["collision"] = collide[i].tolist() if row["valid"] else None
        rows.append(out)
    return rows


def evaluate(
    samples: Sequence[Sample],
    predictions: Sequence[Prediction],
    reward_cfg: RewardConfig,
    protocols: Sequence[str] = ("stp3", "uniad", "autodrive_r2"),
    drop_invalid_like_released: bool = False,
    *,
    exclude_gt_collisions: bool = False,
    ego: EgoBox | None = None,
    limits: FeasibilityLimits = FeasibilityLimits(),  # noqa: B008 (frozen, immutable)
) -> EvalResult:
    """Evaluate ``predictions[i]`` against ``samples[i]``.

    ``exclude_gt_collisions`` (ST-P3's option): a step where the ground-truth
    trajectory itself overlaps an agent does not count as a collision of the
    prediction; how many such steps there were is always reported.
    ``ego``: the ego box of the collision check; by default the one the samples'
    dataset records (``r2dist.driving.vehicle.ego_box``).
    """
    if not samples:
        raise ValueError("evaluate: no samples")
    if len(predictions) != len(samples):
        raise ValueError(f"evaluate: {len(predictions)} predictions for {len(samples)} samples")
    check_protocols(protocols)
    ego = ego or dataset_ego_box([s.meta for s in samples])
    traj, valid, fmt = predictions_to_trajectories(predictions)
    targets, v0 = targets_of(samples)
    rewards = score_trajectories(traj, valid, fmt, targets, v0, reward_cfg)

    pred = np.where(valid[:, None, None], traj, 0.0)  # finite rows for the vectorised maths
    errors = l2_errors(pred, targets)
    agents = AgentBoxes.from_samples([s.agents for s in samples])
    eps = reward_cfg.heading_eps
    collide = collision_flags(pred, agents, eps, ego)
    gt_collide = collision_flags(targets, agents, eps, ego)
    if exclude_gt_collisions:
        collide &= ~gt_collide
    feasible = violations(pred, v0, reward_cfg.wheelbase, eps, limits)

    counted = valid if drop_invalid_like_released else np.ones_like(valid)
    n_counted, n_valid = int(counted.sum()), int(valid.sum())
    step_l2 = _mean_or_none(errors[valid])
    step_col = _mean_or_none(collide[valid].astype(np.float64), 100.0)
    metrics: dict[str, Any] = _protocol_blocks(protocols, step_l2, step_col)
    metrics.update(
        valid_rate=n_valid / n_counted if n_counted else 0.0,
        num_samples=n_counted,
        num_valid=n_valid,
        reward=_reward_means(rewards.subset(counted), n_valid),
        feasibility={k: float(feasible[k][valid].mean()) if n_valid else None for k in CHECKS},
        options={
            "exclude_gt_collisions": exclude_gt_collisions,
            "gt_collision_steps": int(gt_collide[valid].sum()),
            "drop_invalid_like_released": drop_invalid_like_released,
            "num_dropped": int(len(samples) - n_counted),
            "ego_length": ego.length,
            "ego_width": ego.width,
        },
    )
    per_sample = _per_sample(samples, rewards, errors, collide)
    return EvalResult(metrics=metrics, per_sample=per_sample, trajectories=traj)
