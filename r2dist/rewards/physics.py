"""Format reward + physics-grounded accuracy reward, vectorised over a batch (docs/method.md §4).

With predicted waypoints p_k, ground truth g_k (k = 1..6), p_0 = g_0 = 0,
v_k = |p_k - p_{k-1}| / dt, v_0 = the current ego speed, and theta_k the
segment heading (``steering="heading"``) or the bicycle steering angle
(``"bicycle"``), theta_0 = 0:

    r_pos = mean |p_k - g_k|^2          r_vel = mean (v_k - v_gt_k)^2
    r_ste = mean wrap(theta_k - theta_gt_k)^2
    r_tem = mean wrap(theta_k - theta_{k-1})^2 + mean (v_k - v_{k-1})^2
    P = sum of lambda_c r_c over the enabled terms
    r_acc = 1 / (1 + P) | exp(-P) | max(-P, neg_floor)   (inv | exp | neg)

The paper writes r_acc = P, which as a reward would teach the policy to be
wrong; docs/method.md §4 maps it through a decreasing transform. An answer whose
lenient parse fails gets the transform's floor (0 for inv/exp, ``neg_floor``
for neg, which also clamps valid answers so that an unparseable answer is
never better than a parsed one) and format 0.
``r2dist.rewards.reference`` is the same formulas per sample in plain Python.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from r2dist.config import RewardConfig
from r2dist.data.schema import NUM_WAYPOINTS, WAYPOINT_DT
from r2dist.driving import kinematics as kin
from r2dist.driving.answer import parse_responses
from r2dist.rewards.batch import RewardBatch

TRANSFORMS = ("inv", "exp", "neg")
STEERINGS = ("heading", "bicycle")
TERMS = ("pos", "ste", "vel", "tem")


def check_reward_config(cfg: RewardConfig) -> None:
    """Raise ValueError naming the first bad ``reward.*`` field."""
    if cfg.transform not in TRANSFORMS:
        raise ValueError(f"reward.transform={cfg.transform!r}; expected one of {TRANSFORMS}")
    if cfg.steering not in STEERINGS:
        raise ValueError(f"reward.steering={cfg.steering!r}; expected one of {STEERINGS}")
    for term in TERMS:
        lam = getattr(cfg, f"lambda_{term}")
        if not (math.isfinite(lam) and lam >= 0):
            raise ValueError(f"reward.lambda_{term}={lam}; expected a finite number >= 0")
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


def accuracy_terms(
    pred: np.ndarray, gt: np.ndarray, v0: np.ndarray, cfg: RewardConfig
) -> dict[str, np.ndarray]:
    """``r_pos``, ``r_ste``, ``r_vel``, ``r_tem``: [B] each, for finite pred/gt [B, 6, 2]."""
    b = pred.shape[0]
    both = np.concatenate([pred, gt], axis=0)  # one kinematics pass for pred and gt
    v_both = kin.speeds(both, WAYPOINT_DT)
    ang_both = _angles(both, cfg)
    v, v_gt = v_both[:b], v_both[b:]
    ang, ang_gt = ang_both[:b], ang_both[b:]
    d_ang = kin.wrap_angle(np.diff(ang, axis=1, prepend=0.0))
    d_v = np.diff(v, axis=1, prepend=np.asarray(v0, dtype=np.float64).reshape(b, 1))
    return {
        "r_pos": ((pred - gt) ** 2).sum(axis=-1).mean(axis=1),
        "r_ste": (kin.wrap_angle(ang - ang_gt) ** 2).mean(axis=1),
        "r_vel": ((v - v_gt) ** 2).mean(axis=1),
        "r_tem": (d_ang**2).mean(axis=1) + (d_v**2).mean(axis=1),
    }


def penalty(terms: dict[str, np.ndarray], cfg: RewardConfig) -> np.ndarray:
    """P = sum of lambda_c r_c over the enabled terms."""
    total = np.zeros_like(terms["r_pos"])
    for term in TERMS:
        if getattr(cfg, f"use_{term}"):
            total = total + getattr(cfg, f"lambda_{term}") * terms[f"r_{term}"]
    return total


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
    p = penalty(terms, cfg)
    r_acc = np.where(valid, transform(p, cfg), accuracy_floor(cfg))
    fmt = (np.asarray(fmt, dtype=bool).reshape(-1) & valid).astype(np.float64)
    reward = r_acc + fmt if cfg.use_format else r_acc.copy()
    zero = {k: np.where(valid, v, 0.0) for k, v in terms.items()}
    return RewardBatch(
        reward=reward,
        format=fmt,
        r_acc=r_acc,
        penalty=np.where(valid, p, 0.0),
        valid=valid,
        **zero,
    )


def score_batch(
    responses: Sequence[str], targets: np.ndarray, v0: np.ndarray, cfg: RewardConfig
) -> RewardBatch:
    """Parse and score model responses against targets [B, 6, 2] with current speeds v0 [B].

    Never raises and never gives NaN for any response text (non-strings are
    invalid answers); raises ValueError only for a bad config or bad targets.
    """
    traj, valid, strict = parse_responses(responses)
    return score_trajectories(traj, valid, strict, targets, v0, cfg)
