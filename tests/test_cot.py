"""Four-step CoT: the template teacher, the rules validator, teacher and judge prompts."""

from __future__ import annotations

import numpy as np
import pytest
from cot_samples import RED, full_response, sample
from hypothesis import given, settings
from hypothesis import strategies as st

from r2dist.data.cot.build import reason_kind
from r2dist.data.cot.facts import motion
from r2dist.data.cot.http_client import EndpointError
from r2dist.data.cot.judge_http import parse_verdict
from r2dist.data.cot.teacher_http import as_response, teacher_prompt
from r2dist.data.cot.template import template_cot
from r2dist.data.cot.validate import expected_sections, validate_cot_rules
from r2dist.data.prompts import format_response, format_waypoints
from r2dist.data.schema import EgoState, Sample

# ----------------------------------------------------------------------------- template


def test_motion_numbers_by_hand():
    hist = tuple(
        EgoState(t, 0.0 if t == 0 else t * 8, 0.0, 0.0, 8.0 + t, (a, b), None)
        for t, a, b in ((-1.0, 0.2, 0.2), (-0.5, 0.4, 0.4), (0.0, 0.6, 0.6))
    )
    s = Sample("h", "i.png", hist, np.ones((6, 2)), ((),) * 6, None, {})
    mo = motion(s, 2)
    assert (mo.ax_avg, mo.ay_avg, mo.v0, mo.v_pred) == (0.4, 0.4, 8.0, 8.2)
    assert (mo.x_next, mo.y_next) == (4.05, 0.05)  # 8*0.5 + 0.5*0.4*0.25; 0.5*0.4*0.25
    assert (mo.x_end, mo.y_end) == (25.8, 1.8)  # 8*3 + 0.5*0.4*9; 0.5*0.4*9
    braking = tuple(
        EgoState(t, 0.0 if t == 0 else t * 4, 0.0, 0.0, 4.0, (-2.0, 0.0), None) for t in (-0.5, 0.0)
    )
    mb = motion(Sample("b", "i.png", braking, np.ones((6, 2)), ((),) * 6, None, {}), 2)
    assert mb.x_end == 4.0  # stops after 2 s at 4*2 - 0.5*2*2^2 instead of reversing


def test_full_template_reads_as_four_steps():
    s = sample(cues=RED)
    text = template_cot(s, "full", 2)
    heads = ["1. Visual analysis", "2. Motion modeling", "3. Logical deductions"]
    heads.append("4. Self-reflection validation")
    pos = [text.index(h) for h in heads]
    assert pos == sorted(pos)
    for phrase in ("Let me think", "Let's break it down", "Hmm", "Wait", "oh, I see"):
        assert phrase in text
    assert "red light detected 30.00 m ahead" in text
    assert "a car 15.00 m ahead, moving at 2.00 m/s" in text
    assert "t-2.5s: [x=-18.75, y=0.00], v=7.00m/s, a=(0.50, 0.25)m/s^2" in text
    assert text.endswith(f"So the final trajectory is {format_waypoints(s.future, 2)}.")
    assert template_cot(s, "full", 2) == text  # deterministic


def test_variants_differ_as_specified():
    s = sample(cues=RED)
    no_refl = template_cot(s, "no_reflection", 2)
    assert "3. Logical deductions" in no_refl and "Self-reflection" not in no_refl
    free = template_cot(s, "no_structure", 2)
    assert "1. Visual" not in free and "ax_avg" in free and "Wait" in free
    brief = template_cot(s, "brief", 1)
    assert brief == (
        "obs: cmd left, light red, lead 15.0. calc: v0=8.0, a_avg=(0.4, 0.1), v_pred=8.2. "
        "logic: keep 8.0, lane. check: 8.0 ok."
    )
    with pytest.raises(ValueError, match="template style"):
        template_cot(s, "none", 2)


def test_template_without_cues_uses_agents():
    s = sample(cues={})
    text = template_cot(s, "full", 2)
    assert "no traffic light detected" in text and "no car directly ahead" in text
    assert validate_cot_rules(s, full_response(s), 2)[0]


@settings(max_examples=40, deadline=None)
@given(
    speed=st.floats(0.0, 30.0),
    ax=st.floats(-4.0, 3.0),
    decimals=st.integers(0, 3),
    style=st.sampled_from(["full", "brief", "no_structure", "no_reflection"]),
)
def test_template_passes_rules_validator(speed, ax, decimals, style):
    s = sample(speed=speed, ax=ax, cues=RED)
    ok, reason = validate_cot_rules(
        s, full_response(s, style, decimals), decimals, expected_sections(style)
    )
    assert ok, reason


# ----------------------------------------------------------------------------- validator


def reject(s: Sample, response: str, expect: int = 4) -> str:
    ok, reason = validate_cot_rules(s, response, 2, expect)
    assert not ok
    return reason


def test_rejects_wrong_average():
    s = sample(cues=RED)
    bad = full_response(s).replace("/6 = 0.45m/s^2", "/6 = 1.20m/s^2")
    assert bad != full_response(s)
    assert reject(s, bad) == "average acceleration ax stated 1.20, computed 0.45"


def test_rejects_wrong_past_speed_and_predicted_speed():
    s = sample(cues=RED)
    bad = full_response(s).replace("v=7.00m/s", "v=7.10m/s")
    assert reject(s, bad) == "past state t-2.5s: v stated 7.10, history 7.00"
    bad = full_response(s).replace("= 8.22m/s", "= 8.50m/s")
    assert reject(s, bad) == "predicted speed v_pred stated 8.50, computed 8.22"
    # within half a unit of the last decimal is fine
    near = full_response(s).replace("v=7.00m/s", "v=7.004m/s")
    assert validate_cot_rules(s, near, 2) == (True, "ok")
    # ay values average exactly 0.125: rounding it up is as right as rounding it down
    up = full_response(s).replace("/6 = 0.12m/s^2", "/6 = 0.13m/s^2")
    assert up != full_response(s) and validate_cot_rules(s, up, 2) == (True, "ok")


def test_rejects_missing_and_misordered_sections():
    s = sample(cues=RED)
    good = full_response(s)
    assert reject(s, good.replace("3. Logical deductions", "Logic")) == (
        "missing section 3 (logical deductions)"
    )
    swapped = good.replace("1. Visual analysis", "@@").replace(
        "2. Motion modeling", "1. Visual analysis"
    )
    swapped = swapped.replace("@@", "2. Motion modeling")
    assert (
        reject(s, swapped)
        == "sections out of order: 2 (motion modeling) before 1 (visual analysis)"
    )
    assert reject(s, good, expect=3).startswith("unexpected section 4")


def test_rejects_wrong_answer_and_format():
    s = sample(cues=RED)
    wrong = s.future.copy()
    wrong[2, 0] += 0.5
    bad = format_response(template_cot(s, "full", 2), wrong, 2)
    assert reject(s, bad) == "final answer waypoint 3 x stated 12.50, target 12.00"
    # One grammar, the format reward's: 5 waypoints or no tags are not the strict answer.
    five = reject(s, format_response("x", s.future[:5], 2))
    assert five.startswith("not in the strict answer format") and "(x6, y6)" in five
    assert reject(s, template_cot(s, "full", 2)).startswith("not in the strict answer format")
    no_avg = format_response(
        "1. Visual analysis\n2. Motion modeling\n3. Logical deductions\n"
        "4. Self-reflection validation",
        s.future,
        2,
    )
    assert reject(s, no_avg).startswith("motion modeling states no average")


def test_validator_reads_paper_latex_form():
    s = sample(cues=RED)
    mo = motion(s, 2)
    chain = (
        "### 1. Visual Analysis\nstraight\n### 2. Motion Modeling\n"
        "$t_1: [x=-18.75, y=0.00], v=7.00m/s, a=(0.50, 0.25)m/s^2$\n"
        f"$a_{{x_{{avg}}}} = (\\sum a_{{x_i}})/N = {mo.ax_avg:.2f}m/s^2 $\n"
        f"$a_{{y_{{avg}}}} = (\\sum a_{{y_i}})/N = {mo.ay_avg:.2f}m/s^2 $\n"
        "### 3. Logical Deductions\nno\n### 4. Self-Reflection Validation\nok"
    )
    assert validate_cot_rules(s, format_response(chain, s.future, 2), 2) == (True, "ok")
    assert reject(s, format_response(chain.replace("t_1:", "t_2:"), s.future, 2)) == (
        "past state t_2: v stated 7.00, history 7.20"
    )


def test_parse_verdict():
    assert parse_verdict('```json\n{"score": 8, "reason": "fine"}\n```') == (8.0, "fine")
    for bad in ("no json", '{"score": "high"}', '{"score": 11}', '{"score": true}'):
        with pytest.raises(EndpointError):
            parse_verdict(bad)


def test_teacher_prompt_and_reply_handling():
    s = sample(cues=RED)
    prompt = teacher_prompt(s, 2, "no_reflection")
    assert "- Answer: " + format_waypoints(s.future, 2) in prompt
    assert "t-2.5s: [-18.75, 0.00], a=(0.50, 0.25), v=7.00, steering=n/a" in prompt
    assert "### 3. Logical Deductions" in prompt and "### 4." not in prompt
    answer = format_waypoints(s.future, 2)
    assert (
        as_response("plain reasoning", s, 2)
        == f"<think>plain reasoning</think><answer>{answer}</answer>"
    )
    assert as_response("<think>r</think>", s, 2) == f"<think>r</think><answer>{answer}</answer>"
    assert as_response("<think>r</think><answer>(1, 2)</answer>", s, 2).endswith("(1, 2)</answer>")
    with pytest.raises(ValueError, match="URL teacher"):
        teacher_prompt(s, 2, "brief")


def test_reason_kind_groups_numbers():
    assert (
        reason_kind("past state t-2.5s: v stated 7.10, history 7.00")
        == "past state t#s: v stated #, history #"
    )
