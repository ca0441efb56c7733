"""The template teacher: a four-step chain of thought written from the sample alone.

Every number is derived from the sample (``facts``) and printed with the given
decimals, so the rules validator can check the chain exactly; the recommended
action and the final trajectory come from the ground-truth future, as a teacher
shown the answer would explain it (docs/method.md §2).
"""

from __future__ import annotations

from r2dist.data.cot.facts import (
    HORIZON_S,
    MAX_ACCEL,
    MAX_BRAKE,
    Motion,
    Plan,
    Scene,
    lead_position,
    motion,
    plan,
    scene,
)
from r2dist.data.prompts import fmt, format_waypoints
from r2dist.data.schema import Sample
from r2dist.driving.kinematics import WAYPOINT_DT

TEMPLATE_STYLES = (
    "full", "brief", "no_structure", "no_reflection", "brief_no_structure", "brief_no_reflection",
)  # fmt: skip
SECTION_TITLES = (
    "Visual analysis",
    "Motion modeling",
    "Logical deductions",
    "Self-reflection validation",
)
_TURN_RAD = 0.35  # final heading beyond this reads as a turn
_SHIFT_M = 1.0  # lateral offset beyond this (without a turn) reads as a lane change
_SPEED_BAND = 1.0  # m/s: final speed within this of v0 reads as "keep speed"
_STOPPED = 0.5  # m/s: slower reads as stopped


def template_cot(sample: Sample, style: str = "full", decimals: int = 2) -> str:
    """The reasoning text (what goes inside ``<think>``) in ``style``."""
    if style not in TEMPLATE_STYLES:
        raise ValueError(f"unknown template style {style!r}; expected one of {TEMPLATE_STYLES}")
    sc, mo, pl = scene(sample), motion(sample, decimals), plan(sample, decimals)
    if style.startswith("brief"):
        return _brief(sc, mo, pl, decimals, style.removeprefix("brief").removeprefix("_"))
    answer = format_waypoints(sample.future, decimals)
    sections = [
        _visual(sample, sc, pl, decimals),
        _motion(sample, mo, pl, decimals),
        _logic(sc, mo, pl, decimals),
    ]
    if style != "no_reflection":
        sections.append(_reflection(mo, pl, decimals))
    closing = f"So the final trajectory is {answer}."
    if style == "no_structure":
        paragraphs = ["\n".join(line.removeprefix("- ") for line in s) for s in sections]
        return "\n\n".join([*paragraphs, closing])
    numbered = [
        "\n".join([f"{i}. {SECTION_TITLES[i - 1]}", *s]) for i, s in enumerate(sections, start=1)
    ]
    return "\n\n".join([*numbered, closing])


def _direction(sc: Scene, pl: Plan) -> str:
    if sc.command is not None:
        return {"left": "left turn", "right": "right turn", "straight": "straight ahead"}[
            sc.command
        ]
    turn = _lateral(pl)
    return "straight ahead" if turn == "lane" else f"{_LATERAL_TEXT[turn]} (the road ahead)"


def _visual(sample: Sample, sc: Scene, pl: Plan, d: int) -> list[str]:
    steer = sample.current.steering
    steer_text = "unknown" if steer is None else f"{fmt(steer, d)} rad"
    return [
        "Let me think about what the image shows.",
        f"- Vehicle's intended direction: {_direction(sc, pl)} (steering angle: {steer_text}).",
        f"- Obstacles ahead: {_obstacles(sc, d)}.",
        f"- Traffic signal: {_signal(sc, d)}.",
    ]


def _obstacles(sc: Scene, d: int) -> str:
    if sc.lead_gap is None:
        car = "no car directly ahead"
    elif sc.from_agents:
        car = f"a road user {fmt(sc.lead_gap, d)} m ahead in my lane"
    else:
        speed = "" if sc.lead_speed is None else f", moving at {fmt(sc.lead_speed, d)} m/s"
        car = f"a car {fmt(sc.lead_gap, d)} m ahead{speed}"
    if not sc.pedestrian:
        return f"{car}; no pedestrian crossing"
    where = "" if sc.pedestrian_distance is None else f" {fmt(sc.pedestrian_distance, d)} m ahead"
    return f"{car}; a pedestrian crossing the road{where}"


def _signal(sc: Scene, d: int) -> str:
    if sc.light is None:
        return "no traffic light detected"
    where = "" if sc.light_distance is None else f" {fmt(sc.light_distance, d)} m ahead"
    return f"{sc.light} light detected{where}"


def _motion(sample: Sample, mo: Motion, pl: Plan, d: int) -> list[str]:
    f = lambda v: fmt(v, d)  # noqa: E731
    lines = [f"Let's break it down using the {mo.n} past time points:"]
    for s in sample.history:
        lines.append(
            f"t{fmt(s.t, 1)}s: [x={f(s.x)}, y={f(s.y)}], v={f(s.speed)}m/s, "
            f"a=({f(s.accel[0])}, {f(s.accel[1])})m/s^2"
        )
    dt = fmt(WAYPOINT_DT, 1)
    sum_ax, sum_ay = _sum_text(mo.ax, d), _sum_text(mo.ay, d)
    lines += [
        "Calculations:",
        f"- Average acceleration: ax_avg = ({sum_ax})/{mo.n} = {f(mo.ax_avg)}m/s^2; "
        f"ay_avg = ({sum_ay})/{mo.n} = {f(mo.ay_avg)}m/s^2",
        f"- Velocity prediction: current speed v0 = {f(mo.v0)}m/s, so "
        f"v_pred = v0 + ax_avg*dt = {_sum_text((mo.v0, mo.ax_avg), d)}*{dt} = {f(mo.v_pred)}m/s",
        f"- Position prediction: x(t+{dt}) = v0*dt + 0.5*ax_avg*dt^2 = {f(mo.x_next)}m, "
        f"y(t+{dt}) = 0.5*ay_avg*dt^2 = {f(mo.y_next)}m; holding this acceleration for "
        f"{fmt(HORIZON_S, 1)}s gives x = {f(mo.x_end)}m, y = {f(mo.y_end)}m",
        f"- Lateral offset: constant acceleration drifts {f(mo.y_end)}m sideways; the planned "
        f"path ends {f(pl.y_end)}m to the {'left' if pl.y_end >= 0 else 'right'}",
    ]
    return lines


def _sum_text(values: tuple[float, ...], d: int) -> str:
    """``a + b - c`` rather than ``a + -b + -c``."""
    text = fmt(values[0], d)
    for v in values[1:]:
        t = fmt(v, d)
        text += f" - {t[1:]}" if t.startswith("-") else f" + {t}"
    return text


def _logic(sc: Scene, mo: Motion, pl: Plan, d: int) -> list[str]:
    f = lambda v: fmt(v, d)  # noqa: E731
    lines = ["Hmm, now the safety checks. If following this trajectory, will the vehicle:"]
    lines.append(f"- Run a red light? -> {_red_light_check(sc, pl, d)}")
    collides, lead_end = pl.collides, lead_position(sc)
    if lead_end is not None:
        collides = collides or pl.x_end >= lead_end
        margin = (
            f"in {fmt(HORIZON_S, 1)}s the car ahead moves to {f(lead_end)}m and I reach "
            f"{f(pl.x_end)}m, a margin of {f(lead_end - pl.x_end)}m"
        )
    elif pl.closest_agent is not None:
        margin = f"the closest road user stays {f(pl.closest_agent)}m from my waypoints"
    else:
        margin = "nothing is in the way"
    lines.append(f"- Collide with car ahead? -> {'yes' if collides else 'no'}: {margin}")
    lines.append(f"- Hit pedestrian crossing? -> {_pedestrian_check(sc, pl, d)}")
    lines.append(f"- Conclusion: {_action(mo, pl, d).capitalize()}.")
    return lines


def _red_light_check(sc: Scene, pl: Plan, d: int) -> str:
    if sc.light != "red":
        return "no, the light is not red" if sc.light else "no, no traffic light is detected"
    if sc.light_distance is None:
        return f"no, the plan slows to {fmt(pl.v_end, d)}m/s"
    crosses = pl.x_end >= sc.light_distance
    rel = "past" if crosses else "before"
    verdict = "yes" if crosses else "no"
    return f"{verdict}, the plan ends at {fmt(pl.x_end, d)}m, {rel} the light at {fmt(sc.light_distance, d)}m"


def _pedestrian_check(sc: Scene, pl: Plan, d: int) -> str:
    if not sc.pedestrian:
        return "no, nobody is crossing"
    if sc.pedestrian_distance is None:
        return f"no, the plan slows to {fmt(pl.v_end, d)}m/s"
    crosses = pl.x_end >= sc.pedestrian_distance
    rel = "past" if crosses else "before"
    return (
        f"{'yes' if crosses else 'no'}, the plan ends at {fmt(pl.x_end, d)}m, {rel} the "
        f"crossing at {fmt(sc.pedestrian_distance, d)}m"
    )


def _lateral(pl: Plan) -> str:
    """One of: left, right, shift left, shift right, lane."""
    if pl.heading_end > _TURN_RAD:
        return "left"
    if pl.heading_end < -_TURN_RAD:
        return "right"
    if pl.y_end > _SHIFT_M:
        return "shift left"
    if pl.y_end < -_SHIFT_M:
        return "shift right"
    return "lane"


def _speed(mo: Motion, pl: Plan) -> str:
    """One of: hold (stay stopped), stop, slow, faster, keep."""
    if pl.v_end < _STOPPED:
        return "hold" if mo.v0 < _STOPPED else "stop"
    if pl.v_end < mo.v0 - _SPEED_BAND:
        return "slow"
    return "faster" if pl.v_end > mo.v0 + _SPEED_BAND else "keep"


_SPEED_TEXT = {
    "hold": ("stay stopped", "hold"),
    "stop": ("stop", "stop"),
    "slow": ("reduce speed to {}m/s", "slow to {}"),
    "faster": ("accelerate to {}m/s", "speed up to {}"),
    "keep": ("keep about {}m/s", "keep {}"),
}
_LATERAL_TEXT = {
    "left": "turning left",
    "right": "turning right",
    "shift left": "shifting left",
    "shift right": "shifting right",
    "lane": "keeping the lane",
}


def _action(mo: Motion, pl: Plan, d: int, brief: bool = False) -> str:
    speed = _SPEED_TEXT[_speed(mo, pl)][brief].format(fmt(pl.v_end, d))
    lateral = _lateral(pl)
    return f"{speed}, {lateral if brief else _LATERAL_TEXT[lateral]}"


def _reflection(mo: Motion, pl: Plan, d: int) -> list[str]:
    f = lambda v: fmt(v, d)  # noqa: E731
    need = pl.accel_needed
    bound = f"at most {fmt(MAX_ACCEL, 1)}" if need >= 0 else f"braking up to {fmt(MAX_BRAKE, 1)}"
    lines = [
        "Wait, let me double-check the plan.",
        f"- Assumption check: the final position (x={f(pl.x_end)}, y={f(pl.y_end)}) lies "
        f"{f(pl.path_length)}m along the path, so it requires an average speed of "
        f"{f(pl.path_length)}/{fmt(HORIZON_S, 1)} = {f(pl.avg_speed)}m/s",
        f"- From v0 = {f(mo.v0)}m/s that needs a constant acceleration of "
        f"2*({f(pl.path_length)} - {f(mo.v0)}*{fmt(HORIZON_S, 1)})/{fmt(HORIZON_S, 1)}^2 = "
        f"{f(need)}m/s^2; the history peaks at {f(mo.ax_peak)}m/s^2 in magnitude and a car manages {bound}m/s^2",
        f"- Is this speed achievable with the vehicle's acceleration history? -> "
        f"{'yes' if pl.achievable else 'no'}",
    ]
    if pl.achievable:
        lines.append("- Adjustment: oh, I see, none is needed; the plan is consistent.")
    else:
        lines.append(
            "- Adjustment: hmm, this is beyond a comfortable maneuver, so the plan must keep "
            "a larger margin; the recorded motion confirms it."
        )
    return lines


def _brief(sc: Scene, mo: Motion, pl: Plan, d: int, ablation: str = "") -> str:
    """The four steps in a few words each, labelled ``obs: calc: logic: check:``.

    The paper's two SFT-data ablations at this length: ``no_structure`` keeps every
    word but the four step labels, ``no_reflection`` drops the check step.
    """
    f = lambda v: fmt(v, d)  # noqa: E731
    obs = [f"cmd {sc.command or 'none'}", f"light {sc.light or 'none'}"]
    obs.append("lead none" if sc.lead_gap is None else f"lead {f(sc.lead_gap)}")
    if sc.pedestrian:
        obs.append("ped")
    calc = f"v0={f(mo.v0)}, a_avg=({f(mo.ax_avg)}, {f(mo.ay_avg)}), v_pred={f(mo.v_pred)}"
    logic = _action(mo, pl, d, brief=True)
    check = f"{f(pl.avg_speed)} {'ok' if pl.achievable else 'hard'}"
    steps = [("obs", ", ".join(obs)), ("calc", calc), ("logic", logic), ("check", check)]
    if ablation == "no_reflection":
        steps = steps[:3]
    if ablation == "no_structure":
        return " ".join(f"{text}." for _, text in steps)
    return " ".join(f"{label}: {text}." for label, text in steps)
