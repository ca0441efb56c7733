"""The accuracy terms of the physics reward, as data (docs/method.md §4).

A term is a named function of the batch's kinematics (predicted and
ground-truth trajectories, their speeds and angles, the current speed) that
gives one error per row, with a default weight. Registering one here with
``@term(name, weight)`` is all a new term needs: the penalty, the config's
``reward.weights``, the logged ``reward/<name>/mean`` metric, the per-sample
rows and the evaluation's reward block all follow from ``TERMS``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from r2dist.driving import kinematics as kin


@dataclass(frozen=True)
class Kinematics:
    """What every term reads, computed once per batch: [B, 6, 2] paths, [B, 6] per segment.

    A term needs nothing else (no import of the data schema): the time step is here,
    and the accelerations a comfort term would compare.
    """

    pred: np.ndarray
    gt: np.ndarray
    v0: np.ndarray  # [B] current speed
    v: np.ndarray
    v_gt: np.ndarray
    angle: np.ndarray  # heading or bicycle steering, per reward.steering
    angle_gt: np.ndarray
    accel: np.ndarray  # longitudinal acceleration, m/s^2 (driving.kinematics.longitudinal_accel)
    accel_gt: np.ndarray
    dt: float  # seconds between waypoints


TermFn = Callable[[Kinematics], np.ndarray]


@dataclass(frozen=True)
class Term:
    """One accuracy term: its [B] error function and its default weight."""

    fn: TermFn
    weight: float


TERMS: dict[str, Term] = {}  # in registration order, which is the order the penalty sums in
PENALTY = "penalty"  # the weighted sum, logged beside the terms


def term(name: str, weight: float) -> Callable[[TermFn], TermFn]:
    """Register ``fn`` as the accuracy term ``name`` with default weight ``weight``."""

    def register(fn: TermFn) -> TermFn:
        if not name.isidentifier() or name in TERMS or name == PENALTY:
            raise ValueError(
                f"reward term {name!r}: expected a new identifier other than {PENALTY!r}"
            )
        TERMS[name] = Term(fn, weight)
        return fn

    return register


def weights_of(overrides: Mapping[str, float]) -> dict[str, float]:
    """Each term's weight: ``reward.weights`` where given, else the term's default.

    An unknown name or a weight that is not a finite number >= 0 is a ValueError
    naming ``reward.weights.<name>``.
    """
    unknown = sorted(set(overrides) - set(TERMS))
    if unknown:
        raise ValueError(
            f"reward.weights.{unknown[0]}: unknown reward term; known: {', '.join(TERMS)}"
        )
    out = {name: float(overrides.get(name, t.weight)) for name, t in TERMS.items()}
    for name, w in out.items():
        if not (math.isfinite(w) and w >= 0):
            raise ValueError(f"reward.weights.{name}={w}; expected a finite number >= 0")
    return out


@term("pos", 1.0)
def position(k: Kinematics) -> np.ndarray:
    """mean |p_k - g_k|^2"""
    return ((k.pred - k.gt) ** 2).sum(axis=-1).mean(axis=1)


@term("ste", 1.0)
def steering(k: Kinematics) -> np.ndarray:
    """mean wrap(theta_k - theta_gt_k)^2"""
    return (kin.wrap_angle(k.angle - k.angle_gt) ** 2).mean(axis=1)


@term("vel", 1.0)
def velocity(k: Kinematics) -> np.ndarray:
    """mean (v_k - v_gt_k)^2"""
    return ((k.v - k.v_gt) ** 2).mean(axis=1)


@term("tem", 1.0)
def temporal(k: Kinematics) -> np.ndarray:
    """mean wrap(theta_k - theta_{k-1})^2 + mean (v_k - v_{k-1})^2, theta_0 = 0, v_0 = ego speed"""
    d_ang = kin.wrap_angle(np.diff(k.angle, axis=1, prepend=0.0))
    d_v = np.diff(k.v, axis=1, prepend=k.v0.reshape(-1, 1))
    return (d_ang**2).mean(axis=1) + (d_v**2).mean(axis=1)
