"""Method fidelity of the data side (issue 11, items 2, 5 and 7).

- SFT ablations act: ``data.cot_style`` rebuilds a sample's own chain in that style.
- Bicycle steering starts from the initial tangent: a constant-radius turn has one angle.
- The rules validator checks every number a template chain states, and only keeps
  responses the strict format reward accepts.
"""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest
from cot_samples import RED, full_response, sample
from hypothesis import given, settings
from hypothesis import strategies as st

from r2dist.data.cot.template import template_cot
from r2dist.data.cot.validate import check_answer, expected_sections, validate_cot_rules
from r2dist.data.prompts import format_response, format_waypoints, sft_response
from r2dist.data.schema import Sample
from r2dist.data.synthetic.generate import generate_sample
from r2dist.data.synthetic.scenarios import KINDS
from r2dist.driving.answer import parse_answer, strict_response
from r2dist.driving.kinematics import bicycle_steering

# ----------------------------------------------------------------------------- item 2

TEACHER = "### 1. Visual Analysis\nTEACHER WORDS\n### 4. Self-Reflection Validation\nfine"


def test_cot_style_rebuilds_a_sample_chain_in_that_style():
    s = dataclasses.replace(sample(cues=RED), cot=TEACHER)
    answer = f"<answer>{format_waypoints(s.future, 2)}</answer>"
    thinks = {}
    for style in ("full", "brief", "no_structure", "no_reflection", "brief_no_structure", "brief_no_reflection", "none"):
        response = sft_response(s, style, 2)
        assert parse_answer(response, strict=True) is not None, style
        assert response.endswith(answer)
        thinks[style] = strict_response(response)[0]
        if style not in ("full", "none"):
            assert thinks[style] == template_cot(s, style, 2)
            assert validate_cot_rules(s, response, 2, expected_sections(style)) == (True, "ok")
    assert thinks["full"] == TEACHER  # the teacher's chain, as built
    assert thinks["none"] == ""  # answer only
    assert thinks["brief"].startswith("obs: ") and "check: " in thinks["brief"]
    # the brief ablations: the same words without the step labels, or without the check
    assert thinks["brief_no_structure"] == re.sub(r"\b(obs|calc|logic|check): ", "", thinks["brief"])
    assert thinks["brief_no_reflection"] == thinks["brief"][: thinks["brief"].index(" check: ")]
    no_refl = thinks["no_reflection"]
    assert "3. Logical deductions" in no_refl and "Self-reflection" not in no_refl
    assert "Wait, let me double-check" not in no_refl
    free = thinks["no_structure"]
    assert not re.search(r"(?m)^\d\. ", free) and "ax_avg" in free and "Wait" in free
    assert all("TEACHER" not in t for style, t in thinks.items() if style != "full")


def test_cot_style_on_a_sample_without_chain_is_the_template():
    s = sample(cues=RED)
    assert strict_response(sft_response(s, "full", 2))[0] == template_cot(s, "full", 2)
    assert strict_response(sft_response(s, "no_reflection", 2))[0] == template_cot(
        s, "no_reflection", 2
    )


# ----------------------------------------------------------------------------- item 5

L = 2.588


def circle(radius: float, speed: float, sign: float = 1.0) -> np.ndarray:
    """[1, 6, 2]: waypoints every 0.5 s at ``speed`` on a circle tangent to the x axis
    at the origin (left turn for sign +1, right for -1)."""
    phi = speed * np.arange(1, 7) * 0.5 / radius
    return np.stack([radius * np.sin(phi), sign * radius * (1 - np.cos(phi))], axis=1)[None]


@pytest.mark.parametrize(
    ("radius", "speed", "sign"),
    [(20.0, 8.0, 1.0), (8.75, 5.1, 1.0), (7.0, 4.6, -1.0), (150.0, 15.0, 1.0)],
)
def test_constant_radius_turn_has_one_steering_angle(radius, speed, sign):
    delta = bicycle_steering(circle(radius, speed, sign), L, 0.05)[0]
    np.testing.assert_allclose(delta, delta[0], rtol=1e-3)  # step 1 included
    # and it is the bicycle angle of the circle, atan(L / R), to the chord error
    # (phi / 2)^2 / 6 of the curvature estimate (phi = the turn over one step)
    phi = speed * 0.5 / radius
    assert delta[0] == pytest.approx(sign * math.atan(L / radius), rel=(phi / 2) ** 2 / 6 + 1e-9)


# ----------------------------------------------------------------------------- item 7

LEAD = {"command": "straight", "lead_gap": 26.38, "lead_speed": 5.5}
PEDESTRIAN = {
    "command": "straight",
    "light": "red",
    "pedestrian": True,
    "pedestrian_distance": 12.0,
}


def steering_sample() -> Sample:
    s = sample(cues=LEAD)
    cur = dataclasses.replace(s.history[-1], steering=0.05)
    return dataclasses.replace(s, history=(*s.history[:-1], cur))


def hard_sample() -> Sample:
    """A future far beyond what the history's speed reaches: not achievable ('hard')."""
    s = sample(speed=1.0, ax=-0.5, cues={})
    return dataclasses.replace(s, future=s.future * 12.0)


@pytest.mark.parametrize(
    ("old", "new", "reason"),
    [
        ("a car 26.38 m ahead", "a car 3.00 m ahead", "lead gap stated 3.00, expected 26.38"),
        ("moving at 5.50 m/s", "moving at 2.00 m/s", "lead speed stated 2.00, expected 5.50"),
        ("steering angle: 0.05 rad", "steering angle: 0.30 rad", "steering angle stated 0.30"),
        ("ax_avg*dt^2 = 4.06m", "ax_avg*dt^2 = 4.50m", "x(t+dt) stated 4.50, expected 4.06"),
        ("gives x = 26.02m", "gives x = 30.00m", "x at 3 s stated 30.00, expected 26.02"),
        ("y = 0.54m", "y = 1.54m", "y at 3 s stated 1.54"),
        ("moves to 42.88m", "moves to 40.00m", "lead position at 3 s stated 40.00, expected 42.88"),
        ("a margin of 18.88m", "a margin of 8.88m", "margin to the lead stated 8.88"),
        ("lies 24.01m", "lies 20.01m", "path length stated 20.01, expected 24.01"),
        ("= 8.00m/s\n", "= 9.00m/s\n", "average speed stated 9.00"),
        ("Keep about 8.01m/s", "Keep about 6.01m/s", "final speed stated 6.01"),
        ("peaks at 0.50m/s^2", "peaks at 0.90m/s^2", "history peak |ax| stated 0.90"),
        ("(0.50 + 0.40 + 0.50", "(0.50 + 0.70 + 0.50", "ax_avg term 2 stated 0.70"),
        ("the 6 past time points", "the 5 past time points", "past time points stated 5"),
        ("(24.00, 0.72).", "(24.00, 0.92).", "restated trajectory waypoint 6 y stated 0.92"),
    ],
)
def test_each_kind_of_number_edited_is_rejected(old, new, reason):
    s = steering_sample()
    good = full_response(s)
    assert validate_cot_rules(s, good, 2) == (True, "ok")
    assert good.count(old) == 1
    ok, why = validate_cot_rules(s, good.replace(old, new), 2)
    assert not ok and why.startswith(reason), why


# A number in a template chain: not part of a word (v0, t_1, ^2), or a time label t-2.5s.
_TOKEN = re.compile(r"(?<![A-Za-z_\d.^])[-+]?(?:\d+\.?\d*|\.\d+)|(?<=\bt)-?\d+\.\d(?=s)")
_COEFFICIENT = re.compile(r"0\.5\*a[xy]_avg")  # the formula's 1/2, not a value


def _edits(think: str):
    """(position, the think with one number changed) for every number of the chain."""
    for m in _TOKEN.finditer(think):
        if _COEFFICIENT.match(think, m.start()):
            continue
        text = m.group().rstrip(".")
        places = len(text.partition(".")[2])
        value = float(text) + (1.37 if places else 1)
        edited = f"{value:.{places}f}" + m.group()[len(text) :]
        yield m.start(), think[: m.start()] + edited + think[m.end() :]


def synthetic(kind: str) -> Sample:
    """A generated scene of ``kind`` (the real cues, histories and futures)."""
    return generate_sample(np.random.default_rng([11, KINDS.index(kind)]), 0, 16, kind)[0]


CHAIN_SAMPLES = {
    "lead and light": lambda: sample(cues=RED),
    "lead, steering": steering_sample,
    "pedestrian, light without distance": lambda: sample(cues=PEDESTRIAN),
    "no cues": lambda: sample(cues={}),
    "beyond the limits": hard_sample,
    **{kind: lambda kind=kind: synthetic(kind) for kind in KINDS},
}
STYLES = ("full", "no_structure", "no_reflection", "brief", "brief_no_structure", "brief_no_reflection")
CHAIN_CASES = [
    (name, style, d)
    for name in CHAIN_SAMPLES
    for style in (STYLES if name not in KINDS else ("full", "no_structure", "brief", "brief_no_structure"))
    for d in ((1, 2) if name not in KINDS else (2,))
]


@pytest.mark.parametrize(("name", "style", "decimals"), CHAIN_CASES)
def test_every_number_of_a_template_chain_is_checked(name, style, decimals):
    """The unedited chain passes; any one of its numbers changed, it is rejected."""
    s = CHAIN_SAMPLES[name]()
    think, expect = template_cot(s, style, decimals), expected_sections(style)
    response = format_response(think, s.future, decimals)
    assert validate_cot_rules(s, response, decimals, expect) == (True, "ok")
    edits = list(_edits(think))
    assert len(edits) >= (5 if style.startswith("brief") else 60)
    for at, edited in edits:
        bad = format_response(edited, s.future, decimals)
        ok, _ = validate_cot_rules(s, bad, decimals, expect)
        assert not ok, f"unchecked number at {think[max(0, at - 40) : at + 20]!r}"


def test_validator_keeps_only_what_the_format_reward_accepts():
    s = sample(cues=RED)
    good = full_response(s)
    assert parse_answer(good, strict=True) is not None
    # an exponent in the answer, the same values
    x0 = format_waypoints(s.future[:1], 2)[1:].split(",")[0]
    exponent = good.replace(f"<answer>({x0},", f"<answer>({float(x0) / 10:g}e1,")
    # a second <think> tag inside the chain
    twice = good.replace("<think>", "<think><think>", 1)
    for bad in (exponent, twice):
        assert bad != good and parse_answer(bad, strict=True) is None
        assert validate_cot_rules(s, bad, 2)[0] is False
        assert check_answer(s, bad, 2).startswith("not in the")
    far = dataclasses.replace(s, future=s.future + 2000.0)  # beyond the reward's 1000 m
    assert check_answer(far, full_response(far), 2).startswith("not in the strict answer format")


_PIECES = st.sampled_from(
    ["<think>", "</think>", "<answer>", "</answer>", " ", "\n", "\u00a0", "(", ")", ",", "r"]
    + ["1", "-2.5", "+.5", "3.", "1e2", "\u0663", "(1, 2)", "(0.5, -1.25)"]
)


@settings(max_examples=300, deadline=None)
@given(
    st.lists(
        st.sampled_from(["(1, 2)", "(0.5,-1.25)", "( 3. , .5 )", "(1e2, 0)", "(\u0663, 1)"]),
        min_size=6,
        max_size=6,
    ),
    st.lists(_PIECES, max_size=6),
    st.lists(_PIECES, max_size=3),
)
def test_response_grammar_is_the_strict_reward_grammar(points, think, tail):
    text = f"<think>{''.join(think)}</think><answer>{', '.join(points)}</answer>{''.join(tail)}"
    read = strict_response(text)
    assert (read is not None) == (parse_answer(text, strict=True) is not None)
    if read is not None:  # the reasoning the CoT builder keeps is the text between the tags
        assert read[0] == "".join(think)
