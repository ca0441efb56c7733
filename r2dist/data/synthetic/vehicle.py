"""Kinematic bicycle model with the limits of a real passenger car.

The reference point is the rear-axle centre (as nuScenes ego poses), so the yaw
rate is ``v * tan(delta) / L``. Limits are applied here, not in the planner,
so no planner bug can produce a physically impossible trajectory.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from r2dist.driving.vehicle import DELTA_MAX, MU, WHEELBASE, G

# The synthetic world's car: the nuScenes wheelbase with round overhangs, so its box
# (4.588 x 1.9 m) is a little larger than the nuScenes one (4.084 x 1.85 m, whose
# wheelbase sits off-centre); the generator records it in every sample's meta.
FRONT_OVERHANG = 0.95  # m ahead of the front axle
REAR_OVERHANG = 1.05  # m behind the rear axle
EGO_LENGTH = WHEELBASE + FRONT_OVERHANG + REAR_OVERHANG  # 4.588 m
EGO_WIDTH = 1.9
FRONT = WHEELBASE + FRONT_OVERHANG  # rear axle -> front bumper, m


@dataclass(frozen=True)
class Limits:
    """Hard physical limits (the planner aims well inside them)."""

    max_accel: float = 3.0  # m/s^2
    max_decel: float = 6.0  # m/s^2 (positive number)
    max_jerk: float = 5.0  # m/s^3
    max_steer: float = DELTA_MAX  # rad at the front wheels
    max_steer_rate: float = 0.6  # rad/s
    max_lat_accel: float = MU * G  # m/s^2: tyre friction


LIMITS = Limits()


@dataclass(frozen=True)
class State:
    """World-frame state of the rear-axle centre."""

    x: float
    y: float
    yaw: float
    v: float  # m/s, >= 0 (no reversing)
    a: float  # longitudinal acceleration, m/s^2
    delta: float  # front-wheel steering angle, rad, positive = left

    def lateral_accel(self) -> float:
        return self.v * self.v * math.tan(self.delta) / WHEELBASE


def _limit_accel(state: State, a_cmd: float, dt: float, lim: Limits) -> float:
    a_target = min(max(a_cmd, -lim.max_decel), lim.max_accel)
    # Ease off braking in time to release it at the jerk limit before v reaches 0
    # (else the car stops with a jolt): ramping |a| to 0 at J sheds
    # a^2 / 2J + |a| dt / 2 of speed in discrete steps, which must stay below v
    # (less two steps of slack for the ramp's last, partial step).
    j = 0.9 * lim.max_jerk
    half = 0.5 * j * dt
    v_spare = max(state.v - 4.0 * half * dt, 0.0)
    a_target = max(a_target, half - math.sqrt(half * half + 2.0 * j * v_spare))
    step = lim.max_jerk * dt
    return state.a + min(max(a_target - state.a, -step), step)


def _limit_steer(state: State, delta_cmd: float, dt: float, lim: Limits) -> float:
    bound = lim.max_steer
    if state.v > 0.1:
        bound = min(bound, math.atan(lim.max_lat_accel * WHEELBASE / (state.v * state.v)))
    target = min(max(delta_cmd, -bound), bound)
    step = lim.max_steer_rate * dt
    return state.delta + min(max(target - state.delta, -step), step)


def step(state: State, a_cmd: float, delta_cmd: float, dt: float, lim: Limits = LIMITS) -> State:
    """Advance by ``dt`` under commanded acceleration and steering, within ``lim``."""
    a = _limit_accel(state, a_cmd, dt, lim)
    delta = _limit_steer(state, delta_cmd, dt, lim)
    v = state.v + a * dt
    if v <= 0.0:  # stopped: hold (the brake absorbs any remaining command)
        v, a = 0.0, 0.0
    ds = 0.5 * (state.v + v) * dt
    dyaw = ds * math.tan(delta) / WHEELBASE
    mid = state.yaw + 0.5 * dyaw
    return replace(
        state,
        x=state.x + ds * math.cos(mid),
        y=state.y + ds * math.sin(mid),
        yaw=state.yaw + dyaw,
        v=v,
        a=a,
        delta=delta,
    )
