"""Coarse labels and scene cues of a converted nuScenes sample (``meta``).

The cues describe t = 0 only (the current keyframe's annotations and the ego
history), so a prompt that quotes them (``data.scene_hints``) leaks nothing
about the future. ``command`` and ``scenario`` are read from the future: they
are labels, the way nuScenes planning work derives its high-level command.
There is no map here, so "the ego lane" is a corridor around the path the ego
would follow at its current curvature: ``y = kappa x^2 / 2``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

COMMAND_OFFSET = 2.0  # m of lateral offset at 3 s for a left / right command
LANE_HALF_WIDTH = 1.75  # m: a lead vehicle's centre lies within this of the path
LEAD_RANGE = 50.0  # m ahead searched for a lead vehicle
PEDESTRIAN_RANGE = 15.0  # m ahead searched for pedestrians
PEDESTRIAN_HALF_WIDTH = 3.0  # m: the lane plus a kerb-side margin
STOP_SPEED = 0.5  # m/s over the last future step: "stop"
TURN_YAW = 0.35  # rad of heading change over 3 s: a turn
SPEED_CHANGE = 1.5  # m/s between now and 3 s: accelerate / decelerate
MAX_CURVATURE = 0.2  # 1/m: clip for the corridor (a 5 m radius)
MIN_CURVATURE_SPEED = 1.0  # m/s: below it the corridor is straight


@dataclass(frozen=True)
class Agent:
    """An annotated object at t = 0 in the current ego frame."""

    category: str
    x: float
    y: float
    speed: float | None  # m/s over the ground, None when not derivable


def command(future: np.ndarray) -> str:
    """High-level command from the lateral offset at 3 s."""
    y = float(future[-1, 1])
    if y > COMMAND_OFFSET:
        return "left"
    if y < -COMMAND_OFFSET:
        return "right"
    return "straight"


def scenario(future: np.ndarray, last_dt: float, yaw_change: float, speed_now: float) -> str:
    """Coarse manoeuvre label: stop, left_turn, right_turn, accelerate, decelerate, straight."""
    speed_end = float(np.hypot(*(future[-1] - future[-2]))) / last_dt
    if speed_end < STOP_SPEED:
        return "stop"
    if yaw_change > TURN_YAW:
        return "left_turn"
    if yaw_change < -TURN_YAW:
        return "right_turn"
    if speed_end - speed_now > SPEED_CHANGE:
        return "accelerate"
    if speed_end - speed_now < -SPEED_CHANGE:
        return "decelerate"
    return "straight"


def path_curvature(speed: float, yaw_rate: float) -> float:
    """Current path curvature (1/m, positive = left), 0 when nearly stopped."""
    if speed < MIN_CURVATURE_SPEED:
        return 0.0
    return max(-MAX_CURVATURE, min(MAX_CURVATURE, yaw_rate / speed))


def _off_path(a: Agent, kappa: float) -> float:
    return abs(a.y - 0.5 * kappa * a.x * a.x)


def scene_cues(agents: list[Agent], kappa: float) -> dict[str, Any]:
    """Lead vehicle and pedestrian cues at t = 0 (light and speed limit are unknown)."""
    leads = [
        a
        for a in agents
        if a.category.startswith("vehicle.")
        and 0.0 < a.x <= LEAD_RANGE
        and _off_path(a, kappa) <= LANE_HALF_WIDTH
    ]
    lead = min(leads, key=lambda a: a.x, default=None)
    peds = [
        math.hypot(a.x, a.y)
        for a in agents
        if a.category.startswith("human.pedestrian")
        and 0.0 < a.x <= PEDESTRIAN_RANGE
        and _off_path(a, kappa) <= PEDESTRIAN_HALF_WIDTH
    ]
    return {
        "light": None,
        "light_distance": None,
        "lead_gap": None if lead is None else lead.x,
        "lead_speed": None if lead is None else lead.speed,
        "pedestrian": bool(peds),
        "pedestrian_distance": min(peds) if peds else None,
        "speed_limit": None,
    }
