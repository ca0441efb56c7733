"""The scenario kinds: how each one sets up a scene, and when a run counts.

A builder draws a scene from ``rng``; ``accept`` checks the simulated run
shows what the kind is about (a red-light run must stop, a turn must turn
within the horizon). Generation redraws until it is accepted.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from r2dist.data.synthetic import traffic
from r2dist.data.synthetic.geometry import lane_change_path, lane_path, turn_path
from r2dist.data.synthetic.planner import (
    A_LAT_COMFORT,
    IDM_ACCEL,
    IDM_DECEL,
    IDM_HEADWAY,
    LINE_GAP,
    STOP_DECEL,
    pedestrian_on_crosswalk,
)
from r2dist.data.synthetic.sim import Trace
from r2dist.data.synthetic.vehicle import FRONT, LIMITS
from r2dist.data.synthetic.world import (
    CROSSWALK_HALF,
    DT,
    INNER_LANE,
    LANE_WIDTH,
    OPP_INNER,
    OPP_OUTER,
    OUTER_LANE,
    ROAD_HALF,
    STOP_LINE_OFFSET,
    T_START,
    Agent,
    Layout,
    Light,
    Motion,
    Scene,
)

KINDS = (
    "cruise",
    "accelerate_from_stop",
    "red_light_stop",
    "green_light_go",
    "lead_vehicle_slow",
    "lead_vehicle_stop",
    "stop_and_go",
    "left_turn",
    "right_turn",
    "lane_change_left",
    "lane_change_right",
    "pedestrian_crossing",
)
SPEED_LIMITS = (8.33, 11.11, 13.89, 16.67, 19.44)  # 30 ... 70 km/h
LEAD_BRAKE = -3.0  # m/s^2: a braking lead (brake lights on) keeps this until it stops
LEAD_START = 1.5  # m/s^2: a lead pulling away keeps this up to the speed limit
ROAD_END = 400.0
HARSH_BRAKE = 5.0  # m/s^2: runs braking harder are redrawn
Rng = np.random.Generator


def _u(rng: Rng, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _limit(rng: Rng, hi: float = 20.0) -> float:
    return float(rng.choice([v for v in SPEED_LIMITS if v <= hi]))


def _lane(rng: Rng) -> float:
    return INNER_LANE if rng.random() < 0.5 else OUTER_LANE


def _other(lane: float) -> float:
    return OUTER_LANE if lane == INNER_LANE else INNER_LANE


def _opposite(rng: Rng, lim: float, x_mid: float, span: float = 240.0) -> list[Agent]:
    lane = OPP_INNER if rng.random() < 0.6 else OPP_OUTER
    return traffic.flow(
        rng, x_mid, lane, math.pi, lim * _u(rng, 0.8, 1.0), span, int(rng.integers(0, 4))
    )


def _lead(rng: Rng, lane: float, gap: float, motion: Motion) -> Agent:
    a = traffic.car(rng, 0.0, lane, 0.0, motion)
    return Agent(
        a.kind, FRONT + gap + a.length / 2, lane, 0.0, a.length, a.width, a.height, motion, a.colour
    )


def _intersection(x_line: float) -> float:
    """Centre of the crossing road for an ego stop line at ``x_line``."""
    return x_line + STOP_LINE_OFFSET + ROAD_HALF


# ----------------------------------------------------------------------------- builders


def cruise(rng: Rng) -> Scene:
    lim, lane = _limit(rng), _lane(rng)
    v0 = lim * _u(rng, 0.75, 1.05)
    agents = []
    if rng.random() < 0.3:
        agents.append(
            _lead(rng, lane, v0 * _u(rng, 3.0, 5.0) + 20.0, Motion(lim * _u(rng, 0.85, 1.0)))
        )
    if rng.random() < 0.5:
        agents += traffic.flow(rng, 60.0, _other(lane), 0.0, lim * _u(rng, 0.8, 1.0), 200.0, 3)
    agents += _opposite(rng, lim, 120.0) + traffic.walkers(rng, 0.0, 150.0)
    return Scene(
        "cruise", Layout(), None, lane_path(lane, 0.0, ROAD_END), v0, lim, "straight", agents=agents
    )


def accelerate_from_stop(rng: Rng) -> Scene:
    lim, lane = _limit(rng), _lane(rng)
    agents = _opposite(rng, lim, 80.0) + traffic.walkers(rng, 0.0, 60.0)
    if rng.random() < 0.4:  # parked or moving cars in the next lane
        agents += traffic.flow(rng, 20.0, _other(lane), 0.0, lim * _u(rng, 0.0, 1.0), 80.0, 2)
    path = lane_path(lane, 0.0, ROAD_END)
    return Scene(
        "accelerate_from_stop",
        Layout(),
        None,
        path,
        0.0,
        lim,
        "straight",
        ego_hold_until=_u(rng, -2.4, 0.0),
        agents=agents,
    )


def red_light_stop(rng: Rng) -> Scene:
    lim, lane = _limit(rng, 12.0), _lane(rng)  # faster approaches stop after the horizon
    phases: tuple[tuple[float, str], ...] = ((T_START, "red"),)
    if rng.random() < 0.2:  # already waiting at the line
        v0, x_line = 0.0, FRONT + LINE_GAP + _u(rng, 0.0, 1.0)
    else:
        # Cruise at v0, brake at STOP_DECEL from t_brake, at rest by 2.7 s.
        v0 = lim * _u(rng, 0.9, 1.0)
        t_brake = _u(rng, max(T_START + 0.5, -v0 / STOP_DECEL), 2.7 - v0 / STOP_DECEL)
        x_line = FRONT + v0 * (t_brake - T_START) + v0 * v0 / (2 * STOP_DECEL) + LINE_GAP
        if rng.random() < 0.3:  # turned yellow before braking; it stays yellow for the horizon
            t_yellow = _u(rng, max(T_START + 0.3, t_brake - 2.0), min(t_brake, 0.0))
            phases = ((T_START, "green"), (t_yellow, "yellow"))
    x_c = _intersection(x_line)
    agents = traffic.walkers(rng, 0.0, x_c)
    if rng.random() < 0.5:
        agents += traffic.queue(rng, x_line, _other(lane), 0.0, int(rng.integers(1, 3)))
    if rng.random() < 0.5:
        agents += traffic.queue(
            rng, x_c + ROAD_HALF + STOP_LINE_OFFSET, OPP_INNER, math.pi, int(rng.integers(1, 3))
        )
    if rng.random() < 0.5:  # crossing traffic has green
        for sign, dx in ((1.0, 0.5), (-1.0, -0.5), (1.0, 1.5)):
            yaw = sign * math.pi / 2
            agents += traffic.flow(
                rng, x_c + dx * LANE_WIDTH, 0.0, yaw, lim * _u(rng, 0.7, 1.0), 120.0, 2
            )
    layout = Layout(intersection_x=x_c, lane_arrow="straight")
    path = lane_path(lane, 0.0, ROAD_END)
    return Scene(
        "red_light_stop", layout, Light(x_line, phases), path, v0, lim, "straight", agents=agents
    )


def green_light_go(rng: Rng) -> Scene:
    lim, lane = _limit(rng), _lane(rng)
    if rng.random() < 0.6:  # waiting at red, turned green at t_g <= 0
        v0, gap0, t_g = 0.0, _u(rng, 1.0, 2.0), _u(rng, -1.2, 0.0)
        phases = ((T_START, "red"), (t_g, "green"))
        starting = Motion(0.0, ((min(t_g + _u(rng, 0.0, 0.5), 0.0), LEAD_START, lim),))
    else:  # approaching on green
        v0 = lim * _u(rng, 0.7, 1.0)
        gap0 = v0 * _u(rng, 4.6, 8.0)
        phases, starting = ((T_START, "green"),), None
    x_line = FRONT + gap0
    x_c = _intersection(x_line)
    agents = traffic.cross_queues(rng, x_c) + traffic.walkers(rng, 0.0, x_c)
    if rng.random() < 0.5:
        agents += traffic.queue(rng, x_line, _other(lane), 0.0, 1, starting)
    if starting is None:
        agents += _opposite(rng, lim, x_c + 40.0, 160.0)
    layout = Layout(intersection_x=x_c, lane_arrow="straight")
    return Scene(
        "green_light_go",
        layout,
        Light(x_line, phases),
        lane_path(lane, 0.0, ROAD_END),
        v0,
        lim,
        "straight",
        agents=agents,
    )


def _following(rng: Rng, kind: str, v0: float, lim: float, lane: float, lead: Agent) -> Scene:
    agents = [lead] + _opposite(rng, lim, 100.0) + traffic.walkers(rng, 0.0, 120.0)
    if rng.random() < 0.4:
        agents += traffic.flow(
            rng, 40.0, _other(lane), 0.0, lead.motion.v0 * _u(rng, 0.8, 1.2), 120.0, 3
        )
    return Scene(
        kind, Layout(), None, lane_path(lane, 0.0, ROAD_END), v0, lim, "straight", agents=agents
    )


def lead_vehicle_slow(rng: Rng) -> Scene:
    lim, lane = _limit(rng), _lane(rng)
    v0 = lim * _u(rng, 0.8, 1.0)
    lead = _lead(rng, lane, _u(rng, 25.0, 70.0), Motion(v0 * _u(rng, 0.2, 0.7)))
    return _following(rng, "lead_vehicle_slow", v0, lim, lane, lead)


def lead_vehicle_stop(rng: Rng) -> Scene:
    lim, lane = _limit(rng), _lane(rng)
    v0 = lim * _u(rng, 0.6, 1.0)
    if rng.random() < 0.4:  # a standing car (brake lights on)
        lead = _lead(rng, lane, _u(rng, 30.0, 80.0), Motion(0.0))
    else:
        brake = ((_u(rng, T_START, -0.5), LEAD_BRAKE, 0.0),)
        lead = _lead(rng, lane, _u(rng, 12.0, 40.0), Motion(v0 * _u(rng, 0.7, 1.0), brake))
    return _following(rng, "lead_vehicle_stop", v0, lim, lane, lead)


def stop_and_go(rng: Rng) -> Scene:
    lim, lane = _limit(rng, 14.0), _lane(rng)
    v_lead = _u(rng, 2.0, 7.0)
    t_brake = T_START + _u(rng, 0.0, 0.8)
    t_stopped = t_brake + v_lead / -LEAD_BRAKE
    t_go = _u(rng, min(t_stopped + 0.3, 0.0), 0.0)
    lead = _lead(
        rng,
        lane,
        2.5 + 1.5 * v_lead * _u(rng, 0.7, 1.3),
        Motion(v_lead, ((t_brake, LEAD_BRAKE, 0.0), (t_go, LEAD_START, lim))),
    )
    return _following(rng, "stop_and_go", v_lead * _u(rng, 0.9, 1.1), lim, lane, lead)


def _turn(rng: Rng, left: bool) -> Scene:
    lim = _limit(rng, 14.0)
    v0 = _u(rng, 5.0, lim)
    lane = INNER_LANE if left else OUTER_LANE
    # Left: into the crossing road's inner lane heading +y (radius 8.75 m);
    # right: into its kerb-side lane heading -y (radius 7 m).
    radius = ROAD_HALF + 0.5 * LANE_WIDTH if left else 7.0
    v_curve = math.sqrt(A_LAT_COMFORT * radius)
    # Reach the arc around t = 0: 4.5 s of approach, slowing to the curve speed.
    x_arc = -T_START * 0.5 * (v0 + v_curve) + _u(rng, -6.0, 8.0)
    x_c = x_arc + ROAD_HALF if left else x_arc + 1.5 * LANE_WIDTH + radius
    path = turn_path(lane, 0.0, x_arc, radius, left)
    light = None
    agents = traffic.walkers(rng, 0.0, x_c)
    if rng.random() < 0.5:
        x_line = x_c - ROAD_HALF - STOP_LINE_OFFSET
        light = Light(x_line, ((T_START, "green"),))
        agents += traffic.cross_queues(rng, x_c)
    if not left:
        agents += _opposite(rng, lim, x_c + 30.0, 120.0)
        if rng.random() < 0.4:
            agents += traffic.flow(
                rng, x_c - 30.0, INNER_LANE, 0.0, lim * _u(rng, 0.7, 1.0), 80.0, 2
            )
    kind, cmd = ("left_turn", "left") if left else ("right_turn", "right")
    return Scene(
        kind, Layout(intersection_x=x_c, lane_arrow=cmd), light, path, v0, lim, cmd, agents=agents
    )


def left_turn(rng: Rng) -> Scene:
    return _turn(rng, True)


def right_turn(rng: Rng) -> Scene:
    return _turn(rng, False)


def _lane_change(rng: Rng, left: bool) -> Scene:
    lim = max(_limit(rng), SPEED_LIMITS[1])
    v0 = lim * _u(rng, 0.8, 1.0)
    y0, y1 = (OUTER_LANE, INNER_LANE) if left else (INNER_LANE, OUTER_LANE)
    t_start = _u(rng, -1.5, 0.0)
    x_start = v0 * (t_start - T_START)
    path = lane_change_path(y0, y1, 0.0, x_start, max(25.0, 4.0 * v0), ROAD_END)
    agents = _opposite(rng, lim, 120.0) + traffic.walkers(rng, 0.0, 150.0)
    if rng.random() < 0.4:  # a slower car ahead in the old lane
        agents.append(_lead(rng, y0, v0 * _u(rng, 2.5, 4.0) + 10.0, Motion(v0 * _u(rng, 0.6, 0.9))))
    kind, cmd = ("lane_change_left", "left") if left else ("lane_change_right", "right")
    return Scene(kind, Layout(), None, path, v0, lim, cmd, lane_change=True, agents=agents)


def lane_change_left(rng: Rng) -> Scene:
    return _lane_change(rng, True)


def lane_change_right(rng: Rng) -> Scene:
    return _lane_change(rng, False)


def pedestrian_crossing(rng: Rng) -> Scene:
    lim, lane = _limit(rng, 14.0), _lane(rng)
    v0 = lim * _u(rng, 0.8, 1.0)
    walk = _u(rng, 1.0, 1.6)
    # Steps off the kerb at t_walk and is still in the road at t = 3 s.
    t_walk = _u(rng, max(T_START, 3.0 - (2 * ROAD_HALF - 0.2) / walk), -0.6 / walk)
    # Far enough for a calm stop once the pedestrian steps out (beyond the IDM gap).
    margin = LINE_GAP + IDM_HEADWAY * v0 + v0 * v0 / (2 * math.sqrt(IDM_ACCEL * IDM_DECEL))
    x_cw = FRONT + v0 * (t_walk - T_START) + margin * _u(rng, 1.0, 1.8) + CROSSWALK_HALF
    agents = []
    for k in range(int(rng.integers(1, 3))):
        side = 1.0 if rng.random() < 0.5 else -1.0  # +1: from the right kerb, walking +y
        t_k = t_walk if k == 0 else _u(rng, T_START, 0.0)  # others may still wait at the kerb
        motion = Motion(0.0, ((t_k, 4.0, walk),))
        x = x_cw + _u(rng, -1.2, 1.2)
        agents.append(
            traffic.pedestrian(rng, x, -side * (ROAD_HALF + 0.3), side * math.pi / 2, motion)
        )
    if rng.random() < 0.5:
        agents += traffic.queue(rng, x_cw + CROSSWALK_HALF + 1.0, OPP_INNER, math.pi, 1)
    if rng.random() < 0.3:
        agents += traffic.queue(rng, x_cw - CROSSWALK_HALF - 1.0, _other(lane), 0.0, 1)
    agents += traffic.walkers(rng, 0.0, x_cw + 40.0)
    layout = Layout(crosswalk_x=x_cw)
    return Scene(
        "pedestrian_crossing",
        layout,
        None,
        lane_path(lane, 0.0, ROAD_END),
        v0,
        lim,
        "straight",
        agents=agents,
    )


# ----------------------------------------------------------------------------- acceptance


def _ego_frame_y(trace: Trace, t: float) -> float:
    """Lateral position at ``t`` in the ego frame at t = 0."""
    e0, e = trace.ego[trace.index(0.0)], trace.ego[trace.index(t)]
    dx, dy = e.x - e0.x, e.y - e0.y
    return -math.sin(e0.yaw) * dx + math.cos(e0.yaw) * dy


def accept(scene: Scene, trace: Trace) -> bool:
    """Does this run show what its kind is about? (Redraw if not.)"""
    i0, i3 = trace.index(0.0), trace.index(3.0)
    v0, v3 = trace.ego[i0].v, trace.ego[i3].v
    accel = np.array([e.a for e in trace.ego])
    jerk = np.abs(np.diff(accel)) / DT
    if accel.min() < -HARSH_BRAKE or jerk.max() > LIMITS.max_jerk + 1e-6:
        return False  # a near-emergency: not the calm expert we want to imitate
    if trace.lead_gap.min() < 1.0:
        return False
    kind = scene.kind
    if kind in ("red_light_stop", "pedestrian_crossing"):
        line = scene.light.stop_x if scene.light else scene.layout.crosswalk_x - CROSSWALK_HALF
        if max(e.x for e in trace.ego) + FRONT > line or (kind == "red_light_stop" and v3 > 0.3):
            return False
    if kind == "pedestrian_crossing":
        return all(pedestrian_on_crosswalk(scene, trace.agents[i]) for i in range(i0, i3 + 1))
    if kind == "green_light_go":
        return trace.ego[i0].x + FRONT < scene.light.stop_x and (scene.ego_v0 > 0 or v3 > v0 + 0.5)
    if kind == "accelerate_from_stop":
        return v3 > v0 + 1.0
    if kind == "stop_and_go":
        return v0 < 4.0 and v3 > v0 + 0.3
    if kind in ("left_turn", "right_turn"):
        sign = 1.0 if kind == "left_turn" else -1.0
        turned = abs(trace.ego[i0].yaw)
        return sign * _ego_frame_y(trace, 3.0) > 1.0 and turned < math.radians(60)
    if kind in ("lane_change_left", "lane_change_right"):
        sign = 1.0 if kind == "lane_change_left" else -1.0  # progress across lanes (world y)
        return sign * (trace.ego[i3].y - trace.ego[i0].y) > 0.8
    return True


BUILDERS: dict[str, Callable[[Rng], Scene]] = {
    "cruise": cruise,
    "accelerate_from_stop": accelerate_from_stop,
    "red_light_stop": red_light_stop,
    "green_light_go": green_light_go,
    "lead_vehicle_slow": lead_vehicle_slow,
    "lead_vehicle_stop": lead_vehicle_stop,
    "stop_and_go": stop_and_go,
    "left_turn": left_turn,
    "right_turn": right_turn,
    "lane_change_left": lane_change_left,
    "lane_change_right": lane_change_right,
    "pedestrian_crossing": pedestrian_crossing,
}
assert tuple(BUILDERS) == KINDS
