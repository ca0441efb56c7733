"""Kinematic feasibility of planned trajectories (the paper's appendix, docs/method.md §5).

Three checks per trajectory, each a violation if it fails at any step:

- lateral acceleration v^2 |kappa| > mu g (side-slip; ``r2dist.driving.vehicle``);
- turning radius 1 / |kappa| < L / sin(delta_max) (tighter than the car can
  steer); only where the vertex speed is at least ``min_speed``, because at
  a crawl 2-decimal waypoints are centimetres apart and their rounding alone
  reads as a sharp turn;
- longitudinal jerk |j| > 2.5 m/s^3 (comfort), with v_0 from the history
  for the first acceleration.

Curvature and speeds come from ``r2dist.driving.kinematics``
(``vertex_curvature``, ``vertex_speeds``, ``jerk``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from r2dist.driving import kinematics as kin
from r2dist.driving.kinematics import WAYPOINT_DT
from r2dist.driving.vehicle import DELTA_MAX, MU, G

CHECKS = ("lateral_accel", "turning_radius", "jerk")


@dataclass(frozen=True)
class FeasibilityLimits:
    """Thresholds of the feasibility checks.

    ``delta_max`` (``r2dist.driving.vehicle.DELTA_MAX``, 0.6 rad) with the nuScenes
    wheelbase 2.588 m gives a minimum turning radius of 2.588 / sin(0.6) = 4.58 m (the
    paper names delta_max but gives no value).
    """

    mu: float = MU
    g: float = G
    delta_max: float = DELTA_MAX  # rad
    jerk_max: float = 2.5  # m/s^3
    min_speed: float = 1.0  # m/s; slower vertices skip the turning-radius check

    def min_radius(self, wheelbase: float) -> float:
        return wheelbase / math.sin(self.delta_max)


def violations(
    traj: np.ndarray,
    v0: np.ndarray,
    wheelbase: float,
    eps: float,
    limits: FeasibilityLimits = FeasibilityLimits(),  # noqa: B008 (frozen, immutable)
    dt: float = WAYPOINT_DT,
) -> dict[str, np.ndarray]:
    """Per-trajectory violation flags, one [B] bool array per check in CHECKS.

    ``traj`` [B, N, 2] must be finite; ``v0`` [B] is the current speed.
    """
    kappa = np.abs(kin.vertex_curvature(traj, eps))
    speed = kin.vertex_speeds(traj, v0, dt)
    lateral = speed**2 * kappa > limits.mu * limits.g
    too_tight = (kappa * limits.min_radius(wheelbase) > 1.0) & (speed >= limits.min_speed)
    jerky = np.abs(kin.jerk(traj, v0, dt)) > limits.jerk_max
    return {
        "lateral_accel": lateral.any(axis=1),
        "turning_radius": too_tight.any(axis=1),
        "jerk": jerky.any(axis=1),
    }
