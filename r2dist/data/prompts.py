"""Prompt and response text: the one place SFT, GRPO and evaluation get it from.

Training and scoring must see byte-identical prompts and answer formats, so every
string the model reads or writes is built here (docs/method.md §1: ego frame at
t = 0, x forward, y left; response ``<think>...</think><answer>(x1, y1), ..., (x6, y6)</answer>``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from r2dist.data.schema import EgoState, Sample
from r2dist.driving.answer import ANSWER_CLOSE, ANSWER_OPEN, THINK_CLOSE, THINK_OPEN
from r2dist.driving.kinematics import NUM_WAYPOINTS

PROMPT_STYLES = ("paper", "brief")
COT_STYLES = (
    "full", "brief", "no_structure", "no_reflection", "brief_no_structure", "brief_no_reflection", "none",
)  # fmt: skip

INSTRUCTION = (
    "You are the planning module of an autonomous vehicle. You are given the front "
    "camera image and the ego vehicle's past status. Plan the ego vehicle's trajectory "
    f"for the next 3 seconds as {NUM_WAYPOINTS} waypoints at 0.5 s intervals, in metres, "
    "in the ego frame at the current time (x forward, y left). Reason step by step inside "
    "<think></think>, then give the waypoints inside <answer></answer> as "
    "(x1, y1), (x2, y2), ..., (x6, y6)."
)
PREDICTION_TASK = (
    f"Predict the ego vehicle's {NUM_WAYPOINTS} waypoints for the next 3 seconds "
    "(t+0.5s ... t+3.0s)."
)
_COMMANDS = {"left": "turn left", "right": "turn right", "straight": "go straight"}
_CUE_NUMBERS = ("light_distance", "lead_gap", "lead_speed", "pedestrian_distance", "speed_limit")


def fmt(value: float, decimals: int) -> str:
    """Fixed-point text with no negative zero ("-0.00" reads as a sign the model must learn)."""
    text = f"{float(value):.{decimals}f}"
    return text[1:] if text.startswith("-") and float(text) == 0.0 else text


def format_waypoints(traj: np.ndarray, decimals: int) -> str:
    """``(x1, y1), (x2, y2), ...`` with fixed decimals."""
    pts = np.asarray(traj, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"expected waypoints of shape [N, 2], got {pts.shape}")
    return ", ".join(f"({fmt(x, decimals)}, {fmt(y, decimals)})" for x, y in pts)


def format_response(think: str, traj: np.ndarray, decimals: int) -> str:
    """The response text; ``r2dist.driving.answer`` is the one grammar that reads it back."""
    return f"{THINK_OPEN}{think}{THINK_CLOSE}{ANSWER_OPEN}{format_waypoints(traj, decimals)}{ANSWER_CLOSE}"


def cues(sample: Sample) -> dict[str, Any]:
    """The generator's scene cues (empty when the source has none, e.g. nuScenes)."""
    c = sample.meta.get("cues")
    return c if isinstance(c, dict) else {}


def _time_label(t: float) -> str:
    return f"t{fmt(t, 1)}s"


def _state_paper(s: EgoState, decimals: int) -> str:
    d = decimals
    steer = "n/a" if s.steering is None else fmt(s.steering, d)
    return (
        f"{_time_label(s.t)}: [{fmt(s.x, d)}, {fmt(s.y, d)}], "
        f"a=({fmt(s.accel[0], d)}, {fmt(s.accel[1], d)}), v={fmt(s.speed, d)}, steering={steer}"
    )


def past_status_block(sample: Sample, decimals: int, style: str = "paper") -> str:
    """The past states, oldest to newest.

    ``paper``: one line per point with position, acceleration, speed, steering.
    ``brief``: the speeds of all points and the current acceleration only; speeds
    carry the longitudinal trend and (ax, ay) the current curvature, in few tokens.
    """
    _check_style(style)
    if style == "paper":
        head = (
            "Past vehicle status (oldest to newest; position [x, y] m, acceleration "
            "a=(ax, ay) m/s^2, speed v m/s, steering rad, positive = left):"
        )
        return "\n".join([head, *(_state_paper(s, decimals) for s in sample.history)])
    cur = sample.current
    speeds = " ".join(fmt(s.speed, decimals) for s in sample.history)
    return f"past v {speeds} a {fmt(cur.accel[0], decimals)} {fmt(cur.accel[1], decimals)}"


def command_line(sample: Sample, style: str = "paper") -> str | None:
    """The navigation command, or None when the sample has none."""
    _check_style(style)
    cmd = cues(sample).get("command")
    if cmd not in _COMMANDS:
        return None
    return f"Navigation command: {_COMMANDS[cmd]}." if style == "paper" else f"cmd {cmd}."


def _known(c: dict[str, Any], key: str) -> float | None:
    v = c.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        return None
    return float(v)


def scene_hint_line(sample: Sample, decimals: int, style: str = "paper") -> str:
    """One line summarising the image cues: light, lead vehicle, pedestrian, limit."""
    _check_style(style)
    c = cues(sample)
    light = c.get("light") if c.get("light") in ("red", "yellow", "green") else None
    values = {k: _known(c, k) for k in _CUE_NUMBERS}
    pedestrian = bool(c.get("pedestrian"))
    if style == "brief":
        return _hints_brief(light, pedestrian, values, decimals)
    return _hints_paper(light, pedestrian, values, decimals)


def _hints_brief(light: str | None, pedestrian: bool, v: dict[str, float | None], d: int) -> str:
    def at(value: float | None, unit: str) -> str:
        return "" if value is None else f" {fmt(value, d)}{unit}"

    parts = [f"light {light}{at(v['light_distance'], 'm')}" if light else "light none"]
    gap = v["lead_gap"]
    parts.append("lead none" if gap is None else f"lead{at(gap, 'm')}{at(v['lead_speed'], 'm/s')}")
    parts.append(f"ped{at(v['pedestrian_distance'], 'm')}" if pedestrian else "ped none")
    if v["speed_limit"] is not None:
        parts.append(f"limit {fmt(v['speed_limit'], d)}")
    return ". ".join(parts) + "."


def _hints_paper(light: str | None, pedestrian: bool, v: dict[str, float | None], d: int) -> str:
    def at(value: float | None, text: str) -> str:
        return "" if value is None else text.format(fmt(value, d))

    parts = [
        f"traffic light {light}{at(v['light_distance'], ' at {} m')}"
        if light
        else "no traffic light"
    ]
    if v["lead_gap"] is None:
        parts.append("no lead vehicle")
    else:
        parts.append(
            f"lead vehicle {fmt(v['lead_gap'], d)} m ahead{at(v['lead_speed'], ' at {} m/s')}"
        )
    if pedestrian:
        parts.append(f"pedestrian crossing{at(v['pedestrian_distance'], ' {} m ahead')}")
    else:
        parts.append("no pedestrian")
    if v["speed_limit"] is not None:
        parts.append(f"speed limit {fmt(v['speed_limit'], d)} m/s")
    return "Scene cues: " + "; ".join(parts) + "."


def annotator_information(sample: Sample, decimals: int) -> str:
    """What the CoT teacher and judge are told of the sample besides the image: the
    command, the past status and the scene hints, in the paper's words."""
    parts = (
        command_line(sample, "paper"),
        past_status_block(sample, decimals, "paper"),
        scene_hint_line(sample, decimals, "paper"),
    )
    return "\n".join(p for p in parts if p)


def build_prompt_text(
    sample: Sample, style: str = "paper", decimals: int = 2, scene_hints: bool = False
) -> str:
    """The user text. ``brief`` drops the constant instruction: a model trained from
    scratch learns the task from the data, and every token counts at ~200 tokens."""
    _check_style(style)
    cmd = command_line(sample, style)
    hints = scene_hint_line(sample, decimals, style) if scene_hints else None
    past = past_status_block(sample, decimals, style)
    if style == "brief":
        first = " ".join(p for p in (cmd, hints) if p)
        return f"{first}\n{past}" if first else past
    parts = [INSTRUCTION, cmd, past, hints, PREDICTION_TASK]
    return "\n".join(p for p in parts if p)


def build_messages(
    sample: Sample,
    style: str = "paper",
    decimals: int = 2,
    scene_hints: bool = False,
    system: str | None = None,
) -> list[dict[str, Any]]:
    """Qwen2.5-VL chat messages; the image part is a placeholder the processor fills."""
    text = build_prompt_text(sample, style, decimals, scene_hints)
    user = {"role": "user", "content": [{"type": "image"}, {"type": "text", "text": text}]}
    if system is None:
        return [user]
    return [{"role": "system", "content": [{"type": "text", "text": system}]}, user]


def sft_response(sample: Sample, cot_style: str = "full", decimals: int = 2) -> str:
    """The SFT target: the chain of ``cot_style``, then the ground-truth answer.

    ``full`` trains the sample's own chain when it has one (the teacher's text, in
    the style its dataset was built with) and the full template otherwise. Every
    other style is written by the template teacher from the sample's own numbers,
    also when the sample carries a chain (``none``: an empty think, answer only).

    Why rebuild rather than refuse: an ablation line (``data.cot_style=no_reflection``)
    must change what is trained on, and the template writes every style exactly
    from the numbers of the same samples (checked by the rules validator), so each
    line acts on the one dataset the recipe names, with no teacher rerun. The
    ablated chains are then the template's words, not the teacher's; to ablate the
    teacher's own text, build one dataset per style
    (``tools/build_cot.py --teacher URL --style no_reflection``) and train it with
    ``full``, which keeps each sample's chain as it was built.
    """
    if cot_style not in COT_STYLES:
        raise ValueError(f"unknown cot_style {cot_style!r}; expected one of {COT_STYLES}")
    if cot_style == "full" and sample.cot is not None:
        think = sample.cot
    elif cot_style == "none":
        think = ""
    else:
        # Imported here: the template builds on this module's formatting.
        from r2dist.data.cot.template import template_cot

        think = template_cot(sample, cot_style, decimals)
    return format_response(think, sample.future, decimals)


def _check_style(style: str) -> None:
    if style not in PROMPT_STYLES:
        raise ValueError(f"unknown prompt style {style!r}; expected one of {PROMPT_STYLES}")
