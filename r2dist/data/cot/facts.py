"""The numbers a four-step chain states, computed once from a sample.

The template teacher prints them and the rules validator checks against them,
so both agree on what "the average acceleration" of a sample is: the mean of the
history values *as the prompt prints them* (rounded to ``decimals``), because
that is all a teacher reading the prompt can know.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from shapely.geometry import Polygon

from r2dist.data.prompts import cues
from r2dist.data.schema import Sample
from r2dist.driving.kinematics import WAYPOINT_DT
from r2dist.driving.vehicle import ego_box

HORIZON_S = 3.0
MAX_ACCEL, MAX_BRAKE = 3.0, 6.0  # m/s^2 a passenger car can comfortably / safely do
_SEG_EPS = 1e-3  # m: shorter segments carry the previous heading


def rnd(value: float, decimals: int) -> float:
    """The value as printed with ``decimals`` digits (no negative zero)."""
    return round(float(value), decimals) + 0.0


@dataclass(frozen=True)
class Motion:
    """Section 2 arithmetic, on printed (rounded) inputs."""

    n: int
    ax: tuple[float, ...]  # per history point, rounded
    ay: tuple[float, ...]
    ax_mean: float  # mean of the rounded values (a teacher may round it either way)
    ay_mean: float
    ax_avg: float  # ... rounded, as the template prints it
    ay_avg: float
    v0: float  # rounded current speed
    v_pred: float  # v0 + ax_avg * dt, rounded
    x_next: float  # constant-acceleration position at t + dt
    y_next: float
    x_end: float  # ... and at t + 3 s (stopping, not reversing)
    y_end: float
    ax_peak: float  # largest |ax| among the rounded history values


def motion(sample: Sample, decimals: int) -> Motion:
    d, dt = decimals, WAYPOINT_DT
    ax = tuple(rnd(s.accel[0], d) for s in sample.history)
    ay = tuple(rnd(s.accel[1], d) for s in sample.history)
    ax_mean, ay_mean = sum(ax) / len(ax), sum(ay) / len(ay)
    ax_avg, ay_avg = rnd(ax_mean, d), rnd(ay_mean, d)
    v0 = rnd(sample.speed, d)
    x_next, y_next = const_accel(v0, ax_avg, ay_avg, dt)
    x_end, y_end = const_accel(v0, ax_avg, ay_avg, HORIZON_S)
    return Motion(
        n=len(ax),
        ax=ax,
        ay=ay,
        ax_mean=ax_mean,
        ay_mean=ay_mean,
        ax_avg=ax_avg,
        ay_avg=ay_avg,
        v0=v0,
        v_pred=rnd(max(0.0, v0 + ax_avg * dt), d),
        x_next=rnd(x_next, d),
        y_next=rnd(y_next, d),
        x_end=rnd(x_end, d),
        y_end=rnd(y_end, d),
        ax_peak=max(abs(a) for a in ax),
    )


def const_accel(v0: float, ax: float, ay: float, t: float) -> tuple[float, float]:
    """Ego-frame position after ``t`` s (heading 0 now, so vy = 0); a braking car stops."""
    if ax < 0 and v0 + ax * t < 0:
        t_x = v0 / -ax
        x = v0 * t_x + 0.5 * ax * t_x**2
    else:
        x = v0 * t + 0.5 * ax * t**2
    return x, 0.5 * ay * t**2


@dataclass(frozen=True)
class Plan:
    """What the ground-truth future implies (sections 3 and 4)."""

    x_end: float
    y_end: float
    path_length: float
    avg_speed: float  # path length / 3 s
    v_end: float  # speed over the last step
    heading_end: float
    accel_needed: float  # constant acceleration from v0 covering the path in 3 s
    achievable: bool
    collides: bool  # the ego box at some waypoint overlaps an agent box of that step
    closest_agent: float | None  # m, centre distance over the 6 steps


def plan(sample: Sample, decimals: int) -> Plan:
    pts = np.vstack([np.zeros((1, 2)), np.asarray(sample.future, dtype=np.float64)])
    seg = np.diff(pts, axis=0)
    lengths = np.hypot(seg[:, 0], seg[:, 1])
    headings, prev = [], 0.0
    for (dx, dy), length in zip(seg, lengths, strict=True):
        prev = math.atan2(dy, dx) if length > _SEG_EPS else prev
        headings.append(prev)
    path = float(lengths.sum())
    v0 = rnd(sample.speed, decimals)
    need = 2.0 * (path - v0 * HORIZON_S) / HORIZON_S**2
    collides, closest = _agent_contacts(sample, pts[1:], headings)
    return Plan(
        x_end=float(pts[-1, 0]),
        y_end=float(pts[-1, 1]),
        path_length=path,
        avg_speed=path / HORIZON_S,
        v_end=float(lengths[-1] / WAYPOINT_DT),
        heading_end=headings[-1],
        accel_needed=need,
        achievable=-MAX_BRAKE <= need <= MAX_ACCEL,
        collides=collides,
        closest_agent=closest,
    )


def _box(x: float, y: float, length: float, width: float, yaw: float) -> Polygon:
    c, s = math.cos(yaw), math.sin(yaw)
    corners = [(length / 2, width / 2), (-length / 2, width / 2), (-length / 2, -width / 2)]
    corners.append((length / 2, -width / 2))
    return Polygon([(x + c * u - s * v, y + s * u + c * v) for u, v in corners])


def _agent_contacts(
    sample: Sample, pts: np.ndarray, headings: list[float]
) -> tuple[bool, float | None]:
    collides, closest = False, None
    for k, ((x, y), yaw) in enumerate(zip(pts, headings, strict=True)):
        ego = _box(float(x), float(y), *ego_box(sample.meta), yaw)
        for box in sample.agents[k]:
            dist = math.hypot(box[0] - x, box[1] - y)
            closest = dist if closest is None else min(closest, dist)
            collides = collides or ego.intersects(_box(*box))
    return collides, closest


@dataclass(frozen=True)
class Scene:
    """Section 1 observations: from the generator's cues, else the agents at step 1."""

    command: str | None
    light: str | None
    light_distance: float | None
    lead_gap: float | None
    lead_speed: float | None
    pedestrian: bool
    pedestrian_distance: float | None
    from_agents: bool  # lead_gap came from the agent boxes, not a cue


def scene(sample: Sample) -> Scene:
    c = cues(sample)

    def num(key: str) -> float | None:
        v = c.get(key)
        ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        return float(v) if ok else None

    gap, from_agents = num("lead_gap"), False
    if "lead_gap" not in c:
        gap, from_agents = _nearest_ahead(sample), True
    light = c.get("light") if c.get("light") in ("red", "yellow", "green") else None
    command = c.get("command") if c.get("command") in ("left", "right", "straight") else None
    return Scene(
        command=command,
        light=light,
        light_distance=num("light_distance"),
        lead_gap=gap,
        lead_speed=None if from_agents else num("lead_speed"),
        pedestrian=bool(c.get("pedestrian")),
        pedestrian_distance=num("pedestrian_distance"),
        from_agents=from_agents,
    )


def lead_position(sc: Scene) -> float | None:
    """Where the lead vehicle is after the horizon at its current speed (None: unknown)."""
    if sc.lead_gap is None or sc.lead_speed is None:
        return None
    return sc.lead_gap + sc.lead_speed * HORIZON_S


def _nearest_ahead(
    sample: Sample, lane_half_width: float = 2.0, reach: float = 60.0
) -> float | None:
    """Distance to the nearest agent centre in the ego lane ahead at the first step."""
    ahead = [b[0] for b in sample.agents[0] if 0.0 < b[0] < reach and abs(b[1]) < lane_half_width]
    return min(ahead) if ahead else None
