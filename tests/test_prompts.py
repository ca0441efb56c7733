"""Prompt and response text (r2dist.data.prompts): exact strings of small cases."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from r2dist.data.prompts import (
    INSTRUCTION,
    PREDICTION_TASK,
    build_messages,
    build_prompt_text,
    fmt,
    format_response,
    format_waypoints,
    past_status_block,
    scene_hint_line,
    sft_response,
)
from r2dist.data.schema import EgoState, Sample
from r2dist.driving.answer import strict_response

FUTURE = np.array(
    [[2.6, -0.001], [5.2, 0.02], [7.8, 0.034], [10.4, 0.04], [13.0, 0.05], [15.6, 0.06]]
)


def sample(cues: dict | None = None, cot: str | None = None) -> Sample:
    history = (
        EgoState(-1.0, -4.25, 0.004, 0.0, 4.0, (1.0, -0.001), None),
        EgoState(-0.5, -2.375, 0.0, 0.0, 4.5, (1.0, 0.0), 0.1),
        EgoState(0.0, 0.0, 0.0, 0.0, 5.0, (1.0, 0.25), 0.125),
    )
    meta = {"source": "test", "scenario": "cruise"}
    if cues is not None:
        meta["cues"] = cues
    return Sample("a", "images/a.png", history, FUTURE, tuple(() for _ in range(6)), cot, meta)


RED_LEFT = {"command": "left", "light": "red", "light_distance": 18.0, "lead_gap": None}
PAST = (
    "Past vehicle status (oldest to newest; position [x, y] m, acceleration a=(ax, ay) m/s^2, "
    "speed v m/s, steering rad, positive = left):\n"
    "t-1.0s: [-4.25, 0.00], a=(1.00, 0.00), v=4.00, steering=n/a\n"
    "t-0.5s: [-2.38, 0.00], a=(1.00, 0.00), v=4.50, steering=0.10\n"
    "t0.0s: [0.00, 0.00], a=(1.00, 0.25), v=5.00, steering=0.12"
)
ANSWER = "(2.60, 0.00), (5.20, 0.02), (7.80, 0.03), (10.40, 0.04), (13.00, 0.05), (15.60, 0.06)"


def test_fmt_fixed_decimals_without_negative_zero():
    assert fmt(-0.004, 2) == "0.00"
    assert fmt(-0.0, 1) == "0.0"
    assert fmt(-0.006, 2) == "-0.01"
    assert fmt(3, 3) == "3.000"
    assert fmt(12.5, 0) == "12"  # round half to even, as Python formats


def test_format_waypoints_and_response():
    assert format_waypoints(FUTURE, 2) == ANSWER
    assert format_waypoints(FUTURE[:2], 1) == "(2.6, 0.0), (5.2, 0.0)"
    assert format_response("ok", FUTURE, 2) == f"<think>ok</think><answer>{ANSWER}</answer>"
    with pytest.raises(ValueError, match=r"\[N, 2\]"):
        format_waypoints(np.zeros((6, 3)), 2)


def test_strict_response_roundtrip_and_rejects():
    think, pts = strict_response(format_response("a\nb", FUTURE, 2))
    assert think == "a\nb"
    np.testing.assert_allclose(pts, np.round(FUTURE, 2) + 0.0)
    assert strict_response(f"<answer>{ANSWER}</answer>") is None
    assert strict_response(f"<think></think><answer>{ANSWER}, (1, x)</answer>") is None
    assert strict_response(f"<think></think><answer>{ANSWER}</answer> trailing") is None
    assert strict_response("<think></think><answer></answer>") is None


@given(st.lists(st.tuples(st.floats(-80, 80), st.floats(-80, 80)), min_size=6, max_size=6))
def test_waypoints_roundtrip_within_half_unit(points):
    traj = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    text = format_waypoints(traj, 2)
    assert "-0.00" not in text
    _, parsed = strict_response(f"<think></think><answer>{text}</answer>")
    assert np.abs(parsed - traj).max() <= 0.005 + 1e-9


def test_past_status_paper_and_brief():
    assert past_status_block(sample(), 2, "paper") == PAST
    assert past_status_block(sample(), 1, "brief") == "past v 4.0 4.5 5.0 a 1.0 0.2"


def test_prompt_paper_exact():
    text = build_prompt_text(sample(RED_LEFT), "paper", 2, scene_hints=True)
    hints = "Scene cues: traffic light red at 18.00 m; no lead vehicle; no pedestrian."
    assert text == "\n".join(
        [INSTRUCTION, "Navigation command: turn left.", PAST, hints, PREDICTION_TASK]
    )
    # No hints, no cues at all: the command line is left out, nothing fails.
    assert build_prompt_text(sample(), "paper", 2) == "\n".join(
        [INSTRUCTION, PAST, PREDICTION_TASK]
    )


def test_prompt_brief_exact():
    s = sample(RED_LEFT)
    assert build_prompt_text(s, "brief", 2) == "cmd left.\npast v 4.00 4.50 5.00 a 1.00 0.25"
    assert build_prompt_text(s, "brief", 1, scene_hints=True) == (
        "cmd left. light red 18.0m. lead none. ped none.\npast v 4.0 4.5 5.0 a 1.0 0.2"
    )
    assert build_prompt_text(sample(), "brief", 1) == "past v 4.0 4.5 5.0 a 1.0 0.2"


def test_scene_hints_all_cues_and_bad_values():
    full = {
        "light": "green",
        "light_distance": None,
        "lead_gap": 12.345,
        "lead_speed": 3.0,
        "pedestrian": True,
        "pedestrian_distance": 8.0,
        "speed_limit": 13.9,
    }
    assert scene_hint_line(sample(full), 1, "paper") == (
        "Scene cues: traffic light green; lead vehicle 12.3 m ahead at 3.0 m/s; "
        "pedestrian crossing 8.0 m ahead; speed limit 13.9 m/s."
    )
    assert scene_hint_line(sample(full), 1, "brief") == (
        "light green. lead 12.3m 3.0m/s. ped 8.0m. limit 13.9."
    )
    odd = {"light": "blue", "lead_gap": float("nan"), "pedestrian": None, "speed_limit": True}
    assert scene_hint_line(sample(odd), 2, "brief") == "light none. lead none. ped none."


def test_messages_shape():
    s = sample(RED_LEFT)
    msgs = build_messages(s, "brief", 2, system="be safe")
    assert msgs == [
        {"role": "system", "content": [{"type": "text", "text": "be safe"}]},
        {
            "role": "user",
            "content": [{"type": "image"}, {"type": "text", "text": build_prompt_text(s, "brief")}],
        },
    ]
    assert [m["role"] for m in build_messages(s)] == ["user"]
    with pytest.raises(ValueError, match="prompt style"):
        build_prompt_text(s, "long", 2)


def test_sft_response_uses_own_cot_then_template():
    assert (
        sft_response(sample(cot="mine"), "full", 2)
        == f"<think>mine</think><answer>{ANSWER}</answer>"
    )
    assert sft_response(sample(), "none", 2) == f"<think></think><answer>{ANSWER}</answer>"
    think, pts = strict_response(sft_response(sample(RED_LEFT), "full", 2))
    assert think.startswith("1. Visual analysis")
    assert pts.shape == (6, 2)
    with pytest.raises(ValueError, match="cot_style"):
        sft_response(sample(), "long", 2)
