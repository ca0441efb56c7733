"""Rule-based planner: the "expert" whose decisions become the ground truth.

Longitudinal: the Intelligent Driver Model (IDM) behind the lead vehicle on
the path; a constant-deceleration stop before a red (or yellow) light's stop
line or a crosswalk with a pedestrian on it; and a curve-speed limit that keeps lateral
acceleration at a comfortable A_LAT_COMFORT. Lateral: pure pursuit on the
reference path (lane centre, turn arc, lane-change curve). Every rule reads
only the current scene, so the future follows from what the t = 0 inputs show.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from r2dist.data.synthetic.vehicle import FRONT, WHEELBASE, State
from r2dist.data.synthetic.world import CROSSWALK_HALF, Agent, AgentState, Scene, on_crosswalk

A_LAT_COMFORT = 3.0  # m/s^2: curve speed v = sqrt(A_LAT_COMFORT * R)
IDM_ACCEL = 1.8  # m/s^2
IDM_DECEL = 2.5  # m/s^2, comfortable
IDM_HEADWAY = 1.5  # s
IDM_GAP = 2.5  # m, standstill gap to a lead vehicle
LINE_GAP = 1.0  # m, standstill gap of the front bumper to a stop line
STOP_DECEL = 2.0  # m/s^2: braking for a stop line starts when this is needed
YELLOW_DECEL = 3.0  # stop at yellow when v^2 / (2 d) <= this, else go
PREVIEW = 80.0  # m of path ahead scanned for curves and obstacles
LEAD_LATERAL = 1.8  # m: a vehicle this close to the path is in the ego's lane
LEAD_ALIGN = 0.7  # ... and heading within ~45 degrees of the path
HOLD_DECEL = 2.0


def idm(v: float, v0: float, gap: float | None, lead_v: float, s0: float) -> float:
    """IDM acceleration; ``gap`` None means free road."""
    free = 1.0 - (v / max(v0, 0.1)) ** 4
    if gap is None:
        return IDM_ACCEL * free
    dv = v - lead_v
    s_star = s0 + max(0.0, v * IDM_HEADWAY + v * dv / (2.0 * math.sqrt(IDM_ACCEL * IDM_DECEL)))
    return IDM_ACCEL * (free - (s_star / max(gap, 0.1)) ** 2)


def stop_accel(v: float, dist: float) -> float:
    """Stop LINE_GAP short of a line ``dist`` ahead of the front bumper.

    Brake at the constant deceleration v^2 / 2d that ends there, once it reaches
    STOP_DECEL; hold when (nearly) stopped at the line. inf: no constraint yet.
    """
    d = dist - LINE_GAP
    if d <= 0.0 or (v < 0.5 and d < 2.0):
        return -HOLD_DECEL
    need = v * v / (2.0 * d)
    return -need if need >= STOP_DECEL else math.inf


@dataclass(frozen=True)
class Lead:
    gap: float  # m, ego front bumper to the lead's rear
    speed: float
    accel: float
    index: int  # into scene.agents


def find_lead(scene: Scene, s_ego: float, agents: list[AgentState]) -> Lead | None:
    """The nearest vehicle ahead whose centre lies within LEAD_LATERAL of the path."""
    ex, ey = scene.path.point_at(s_ego)
    idx = [
        i
        for i, (spec, st) in enumerate(zip(scene.agents, agents, strict=True))
        if spec.kind == "vehicle" and math.hypot(st.x - ex, st.y - ey) <= PREVIEW
    ]
    if not idx:
        return None
    xs, ys = [agents[i].x for i in idx], [agents[i].y for i in idx]
    s, lat = scene.path.project_many(xs, ys, s_ego - 10.0, s_ego + PREVIEW + 10.0)
    best: Lead | None = None
    for k, i in enumerate(idx):
        spec, st = scene.agents[i], agents[i]
        gap = s[k] - spec.length / 2 - (s_ego + FRONT)
        if abs(lat[k]) > LEAD_LATERAL or s[k] <= s_ego or gap < -spec.length:
            continue
        if math.cos(spec.yaw - scene.path.heading_at(s[k])) < LEAD_ALIGN:
            continue  # crossing or oncoming traffic is not a lead to follow
        if best is None or gap < best.gap:
            best = Lead(gap=gap, speed=st.v, accel=st.a, index=i)
    return best


def pedestrian_on_crosswalk(scene: Scene, agents: list[AgentState]) -> bool:
    return any(
        spec.kind == "pedestrian" and on_crosswalk(scene.layout, st.x, st.y)
        for spec, st in zip(scene.agents, agents, strict=True)
    )


class Planner:
    """Stateful only in its yellow-light decision, which is taken once."""

    def __init__(self, scene: Scene) -> None:
        self.scene = scene
        self.stop_at_yellow: bool | None = None
        self.s = 0.0  # last arc length, to search the path near it
        self.lead: Lead | None = None  # the last step's lead vehicle
        path = scene.path
        light = scene.light
        self.s_light = None if light is None else path.project(light.stop_x, path.xy[0, 1])[0]
        cw = scene.layout.crosswalk_x
        self.s_crosswalk = (
            None if cw is None else path.project(cw - CROSSWALK_HALF, path.xy[0, 1])[0]
        )

    def _stop_lines(self, t: float, s: float, v: float, agents: list[AgentState]) -> list[float]:
        """Arc lengths the front bumper must stay behind now."""
        lines = []
        front = s + FRONT
        if self.s_light is not None and self.scene.light is not None and front < self.s_light + 0.5:
            colour = self.scene.light.colour(t)
            if colour == "yellow" and self.stop_at_yellow is None:
                d = max(self.s_light - front, 0.1)
                self.stop_at_yellow = v * v / (2.0 * d) <= YELLOW_DECEL
            if colour == "red" or (colour == "yellow" and self.stop_at_yellow):
                lines.append(self.s_light)
        if (
            self.s_crosswalk is not None
            and front < self.s_crosswalk + 0.5
            and pedestrian_on_crosswalk(self.scene, agents)
        ):
            lines.append(self.s_crosswalk)
        return lines

    def _curve_accel(self, s: float, v: float) -> float:
        path = self.scene.path
        lo, hi = np.searchsorted(path.s, [s, s + PREVIEW])
        kappa = np.abs(path.curvature[lo:hi])
        if not len(kappa) or kappa.max() < 1e-4:
            return math.inf
        v_curve = np.sqrt(A_LAT_COMFORT / np.maximum(kappa, 1e-6))
        d = np.maximum(path.s[lo:hi] - s, 0.0)
        # Constant deceleration that reaches each point's curve speed in time.
        need = (v_curve**2 - v * v) / (2.0 * np.maximum(d, 2.0))
        here = 1.5 * (float(v_curve[0]) - v)
        return min(float(need.min()), here) if v > float(v_curve.min()) else math.inf

    def longitudinal(self, t: float, state: State, s: float, agents: list[AgentState]) -> float:
        sc = self.scene
        if sc.ego_hold_until is not None and t < sc.ego_hold_until:
            return -HOLD_DECEL
        v = state.v
        a = idm(v, sc.speed_limit, None, 0.0, IDM_GAP)
        lead = self.lead = find_lead(sc, s, agents)
        if lead is not None:
            a = min(a, idm(v, sc.speed_limit, lead.gap, lead.speed, IDM_GAP))
        for line in self._stop_lines(t, s, v, agents):
            a = min(a, stop_accel(v, line - (s + FRONT)))
        return min(a, self._curve_accel(s, v))

    def steering(self, state: State, s: float) -> float:
        """Pure pursuit towards the path point one look-ahead distance ahead."""
        look = max(4.0, 0.8 * state.v)
        tx, ty = self.scene.path.point_at(s + look)
        alpha = math.atan2(ty - state.y, tx - state.x) - state.yaw
        alpha = (alpha + math.pi) % (2 * math.pi) - math.pi
        dist = max(math.hypot(tx - state.x, ty - state.y), 1e-3)
        return math.atan2(2.0 * WHEELBASE * math.sin(alpha), dist)

    def command(
        self, t: float, state: State, agents: list[AgentState]
    ) -> tuple[float, float, float]:
        """(acceleration, steering, arc length of the ego on its path)."""
        s, _ = self.scene.path.project(state.x, state.y, self.s - 5.0, self.s + 20.0)
        self.s = s
        return self.longitudinal(t, state, s, agents), self.steering(state, s), s


def agent_step(spec: Agent, st: AgentState, t: float, dt: float) -> AgentState:
    """Advance a scripted agent along its (fixed) yaw."""
    a = spec.motion.accel(t, st.v)
    v = max(st.v + a * dt, 0.0)
    ds = 0.5 * (st.v + v) * dt
    return AgentState(x=st.x + ds * math.cos(spec.yaw), y=st.y + ds * math.sin(spec.yaw), v=v, a=a)
