"""Format reward + physics-grounded accuracy reward, vectorised over a batch (docs/method.md §4).

With predicted waypoints p_k, ground truth g_k (k = 1..6), p_0 = g_0 = 0,
v_k = |p_k - p_{k-1}| / dt, v_0 = the current ego speed, and theta_k the
segment heading (``steering="heading"``) or the bicycle steering angle
(``"bicycle"``), theta_0 = 0, the accuracy terms r_c of ``r2dist.rewards.terms``
(pos, ste, vel, tem) give

    P = sum of w_c r_c over the terms (w_c = reward.weights.<c>; 0 turns a term off)
    r_acc = 1 / (1 + P) | exp(-P) | max(-P, neg_floor)   (inv | exp | neg)

The paper writes r_acc = P, which as a reward would teach the policy to be
wrong; docs/method.md §4 maps it through a decreasing transform. An answer whose
lenient parse fails gets the transform's floor (0 for inv/exp, ``neg_floor``
for neg, which also clamps valid answers so that an unparseable answer is
never better than a parsed one) and format 0.
``tests/reward_oracle.py`` is the same formulas per sample in plain Python.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from r2dist.config import RewardConfig
from r2dist.driving import kinematics as kin
from r2dist.driving.answer import parse_responses
from r2dist.driving.kinematics import NUM_WAYPOINTS, WAYPOINT_DT
from r2dist.rewards.batch import RewardBatch
from r2dist.rewards.terms import PENALTY, TERMS, Kinematics, weights_of

TRANSFORMS = ("inv", "exp", "neg")
STEERINGS = ("heading", "bicycle")


def check_reward_config(cfg: RewardConfig) -> None:
    """Raise ValueError naming the first bad ``reward.*`` field."""
    if cfg.transform not in TRANSFORMS:
        raise ValueError(f"reward.transform={cfg.transform!r}; expected one of {TRANSFORMS}")
    if cfg.steering not in STEERINGS:
        raise ValueError(f"reward.steering={cfg.steering!r}; expected one of {STEERINGS}")
    weights_of(cfg.weights)
    if not (math.isfinite(cfg.wheelbase) and cfg.wheelbase > 0):
        raise ValueError(f"reward.wheelbase={cfg.wheelbase}; expected > 0")
    if not (math.isfinite(cfg.heading_eps) and cfg.heading_eps > 0):
        # > 0 keeps every divisor (a segment length) away from zero
        raise ValueError(f"reward.heading_eps={cfg.heading_eps}; expected > 0")
    if not math.isfinite(cfg.neg_floor):
        raise ValueError(f"reward.neg_floor={cfg.neg_floor}; expected a finite number")


def _angles(traj: np.ndarray, cfg: RewardConfig) -> np.ndarray:
    if cfg.steering == "bicycle":
        return kin.bicycle_steering(traj, cfg.wheelbase, cfg.heading_eps)
    return kin.headings(traj, cfg.heading_eps)


def kinematics(pred: np.ndarray, gt: np.ndarray, v0: np.ndarray, cfg: RewardConfig) -> Kinematics:
    """Speeds and angles of finite pred/gt [B, 6, 2], in one pass over both."""
    b = pred.shape[0]
    both = np.concatenate([pred, gt], axis=0)
    v_both = kin.speeds(both, WAYPOINT_DT)
    ang_both = _angles(both, cfg)
    v0 = np.asarray(v0, dtype=np.float64).reshape(b)
    a_both = kin.longitudinal_accel(both, np.concatenate([v0, v0]), WAYPOINT_DT)
    return Kinematics(
        pred,
        gt,
        v0,
        v_both[:b],
        v_both[b:],
        ang_both[:b],
        ang_both[b:],
        a_both[:b],
        a_both[b:],
        WAYPOINT_DT,
    )


def accuracy_terms(
    pred: np.ndarray, gt: np.ndarray, v0: np.ndarray, cfg: RewardConfig
) -> dict[str, np.ndarray]:
    """Every registered term, [B] each, for finite pred/gt [B, 6, 2]."""
    k = kinematics(pred, gt, v0, cfg)
    return {name: t.fn(k) for name, t in TERMS.items()}


def penalty(terms: dict[str, np.ndarray], cfg: RewardConfig) -> np.ndarray:
    """P = sum of w_c r_c over the terms whose weight is not 0."""
    total = np.zeros(len(next(iter(terms.values()))))
    for name, w in weights_of(cfg.weights).items():
        if w:
            total = total + w * terms[name]
    return total


def term_names(cfg: RewardConfig) -> tuple[str, ...]:
    """The names in ``RewardBatch.terms`` of the built-in reward (none for ``reward.custom``)."""
    return () if cfg.custom else (*TERMS, PENALTY)


def accuracy_floor(cfg: RewardConfig) -> float:
    """r_acc of an unparseable answer."""
    return cfg.neg_floor if cfg.transform == "neg" else 0.0


def transform(p: np.ndarray, cfg: RewardConfig) -> np.ndarray:
    """The decreasing map from penalty to accuracy reward."""
    if cfg.transform == "inv":
        return 1.0 / (1.0 + p)
    if cfg.transform == "exp":
        return np.exp(-p)
    return np.maximum(-p, cfg.neg_floor)


def score_trajectories(
    traj: np.ndarray,
    valid: np.ndarray,
    fmt: np.ndarray,
    targets: np.ndarray,
    v0: np.ndarray,
    cfg: RewardConfig,
) -> RewardBatch:
    """Rewards of parsed trajectories [B, 6, 2] (rows where ``valid`` is False are ignored).

    ``fmt`` [B] bool is the strict-format flag; it counts only on valid rows.
    """
    check_reward_config(cfg)
    targets = np.asarray(targets, dtype=np.float64)
    v0 = np.asarray(v0, dtype=np.float64).reshape(-1)
    valid = np.asarray(valid, dtype=bool).reshape(-1)
    b = valid.shape[0]
    if targets.shape != (b, NUM_WAYPOINTS, 2) or v0.shape != (b,):
        raise ValueError(
            f"expected targets [{b}, {NUM_WAYPOINTS}, 2] and v0 [{b}], "
            f"got {list(targets.shape)} and {list(v0.shape)}"
        )
    if not (np.isfinite(targets).all() and np.isfinite(v0).all()):
        raise ValueError("targets and v0 must be finite (a dataset error, not a model one)")
    pred = np.where(valid[:, None, None], np.asarray(traj, dtype=np.float64), 0.0)
    terms = accuracy_terms(pred, targets, v0, cfg)
    fmt = (np.asarray(fmt, dtype=bool).reshape(-1) & valid).astype(np.float64)
    reward, r_acc, p = combine_terms(terms, valid, fmt, cfg)
    terms[PENALTY] = p
    return RewardBatch(
        reward, fmt, r_acc, valid, {k: np.where(valid, v, 0.0) for k, v in terms.items()}
    )


def combine_terms(
    terms: Mapping[str, np.ndarray], valid: np.ndarray, fmt: np.ndarray, cfg: RewardConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(reward, r_acc, penalty) [B] from the unweighted accuracy terms under ``cfg``'s
    weights, transform and format switch; ``fmt`` counts only on valid rows.

    Also how a sweep scores every variant's answers with one reward (the baseline's):
    an evaluation records each term unweighted, so a variant trained with a term
    switched off is still compared under the same yardstick.
    """
    valid = np.asarray(valid, dtype=bool)
    p = penalty(dict(terms), cfg)
    r_acc = np.where(valid, transform(p, cfg), accuracy_floor(cfg))
    reward = r_acc + fmt if cfg.use_format else r_acc.copy()
    return reward, r_acc, p


def score_batch(
    responses: Sequence[str], targets: np.ndarray, v0: np.ndarray, cfg: RewardConfig
) -> RewardBatch:
    """Parse and score model responses against targets [B, 6, 2] with current speeds v0 [B].

    Never raises and never gives NaN for any response text (non-strings are
    invalid answers); raises ValueError only for a bad config or bad targets.
    """
    traj, valid, strict = parse_responses(responses)
    return score_trajectories(traj, valid, strict, targets, v0, cfg)
