"""The rules validator: every number a chain states is checked against the sample.

A chain that quotes a wrong speed or a wrong gap teaches the model to invent
numbers, so one such error rejects the chain, with the reason.

What is checked. The response must parse with the strict reader of
``r2dist.driving.answer`` (the format reward), so no kept target scores format 0,
and its answer must be the ground truth. In the chain: the section headers; every
past state quoted with ``v=`` and ``a=(ax, ay)``; the average accelerations (both
required) with the terms and count of their sums; and each number in the
phrases of the chain the template teacher writes (``_CLAIMS``: the steering
angle, the lead's gap, speed and position in 3 s, the light and crossing
distances, the count of past points, v0, the predicted speed and positions, the
3 s extrapolation and drift, the plan's end, final speed, path length, average
speed, needed acceleration and margins, the history's peak, the constants dt,
3 s and the acceleration limits, the restated final trajectory, and the brief
style's numbers). A template chain states no number outside these, so each of
its numbers is checked; a URL teacher's chain is checked wherever it uses them,
and a number it states in other words is left to the judge.

Tolerance. A stated number passes within ``tolerance(decimals)``: half a unit of
the last of ``decimals`` digits (plus 1e-9 for float noise) of the value it names.
That value is the sample's own for a quoted input (history, cues, answer,
constants) and for what the template derives from the answer and the cues (path
length, margins, ...). A result of the motion arithmetic (predicted speed and
positions) may instead follow from the chain's own stated v0 and averages (each
already checked): an average of exactly x.xx5 may be rounded either way.
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from r2dist.data.cot.facts import (
    HORIZON_S,
    MAX_ACCEL,
    MAX_BRAKE,
    Motion,
    Plan,
    Scene,
    const_accel,
    lead_position,
    motion,
    plan,
    scene,
)
from r2dist.data.prompts import fmt
from r2dist.data.schema import Sample
from r2dist.driving.answer import strict_response
from r2dist.driving.kinematics import NUM_WAYPOINTS, WAYPOINT_DT

NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)"
_NUM_RE = re.compile(NUM)
# (number, title, numbered-header pattern, brief label)
_SECTIONS = (
    (1, "visual analysis", r"visual\s+analysis", "obs"),
    (2, "motion modeling", r"motion\s+modell?ing", "calc"),
    (3, "logical deductions", r"logical\s+deductions?", "logic"),
    (4, "self-reflection validation", r"self[- ]?reflection(?:\s+validation)?", "check"),
)
_LABEL_S = re.compile(rf"\bt\s*=?\s*({NUM})\s*s\b")  # t-2.5s, t=-2.5 s
_LABEL_K = re.compile(r"\bt_\{?(\d+)\}?")  # t_1 ... t_n (the paper's form)
_POS = re.compile(rf"\[\s*(?:x\s*=\s*)?({NUM})\s*,\s*(?:y\s*=\s*)?({NUM})\s*\]")
_V = re.compile(rf"(?<![\w.])v\s*=\s*({NUM})")
_A = re.compile(rf"(?<![\w.])a\s*=\s*\(\s*({NUM})\s*,\s*({NUM})\s*\)")
_AX_AVG = r"(?:\bax_avg|a_\{?x_\{?avg\}?\}?)"
_AY_AVG = r"(?:\bay_avg|a_\{?y_\{?avg\}?\}?)"
_A_AVG = re.compile(rf"\ba_avg\s*=\s*\(\s*({NUM})\s*,\s*({NUM})\s*\)")
_V0 = re.compile(rf"\bv_?0\s*=\s*({NUM})")
_SUM = re.compile(rf"\b(a[xy])_avg\s*=\s*\(\s*({NUM}(?:\s*[-+]\s*{NUM})*)\s*\)\s*/\s*({NUM})\s*=")
_PAIR = rf"\(\s*{NUM}\s*,\s*{NUM}\s*\)"
_RESTATED = re.compile(rf"final\s+trajectory\s+is\s+({_PAIR}(?:\s*,\s*{_PAIR})*)", re.I)
_T_MATCH = 0.051  # s: a printed time label (1 decimal) names the nearest history point
_Expected = float | tuple[float, ...] | None  # a value, or the values that are right
_STRICT = (
    "not in the strict answer format of r2dist.driving.answer: <think>...</think>"
    "<answer>(x1, y1), ..., (x6, y6)</answer>, plain decimals within 1000 m, each tag once"
)


def tolerance(decimals: int) -> float:
    """How far a stated number may be from the value it names."""
    return 0.5 * 10.0**-decimals + 1e-9


def validate_cot_rules(
    sample: Sample, response: str, decimals: int = 2, expect_sections: int = 4
) -> tuple[bool, str]:
    """(ok, reason) for a full response ``<think>...</think><answer>...</answer>``.

    ``expect_sections``: 4 (full), 3 (no reflection: section 4 must be absent) or
    0 (no structure: not checked). Brief chains use ``obs: calc: logic: check:``.
    """
    reason = check_answer(sample, response, decimals)
    if reason:
        return False, reason
    think = strict_response(response)[0]  # type: ignore[index]  # checked above
    facts = _facts(sample, think, expect_sections, decimals)
    for check in (
        lambda: _check_sections(think, expect_sections),
        lambda: _check_motion(facts),
        lambda: _check_claims(think, facts),
    ):
        reason = check()
        if reason:
            return False, reason
    return True, "ok"


def check_answer(sample: Sample, response: str, decimals: int = 2) -> str:
    """ "" when the response is in the strict answer format with the target waypoints,
    else why not."""
    parsed = strict_response(response)
    if parsed is None:
        return _STRICT
    return _check_points(sample, parsed[1], "final answer", tolerance(decimals), decimals)


def _check_points(sample: Sample, pts: np.ndarray, what: str, tol: float, d: int) -> str:
    if len(pts) != NUM_WAYPOINTS:
        return f"{what} has {len(pts)} waypoints, expected {NUM_WAYPOINTS}"
    err = np.abs(pts - np.asarray(sample.future))
    if err.max() > tol:
        k, c = np.unravel_index(int(err.argmax()), err.shape)
        return (
            f"{what} waypoint {k + 1} {'xy'[c]} stated {fmt(pts[k, c], d)}, "
            f"target {fmt(sample.future[k, c], d)}"
        )
    return ""


# ----------------------------------------------------------------------------- sections


def _section_starts(think: str) -> dict[int, int]:
    """Position of each section's first header; brief labels only if no numbered one."""
    starts = {}
    for num, _, pattern, _ in _SECTIONS:
        m = re.search(rf"(?im)^[\s#*>]*{num}\s*[.):]\s*\**\s*{pattern}", think)
        if m:
            starts[num] = m.start()
    if starts:
        return starts
    for num, _, _, label in _SECTIONS:
        m = re.search(rf"(?im)(?:^|\.\s+){label}\s*:", think)
        if m:
            starts[num] = m.start()
    return starts


def _check_sections(think: str, expect: int) -> str:
    if expect == 0:
        return ""
    if expect not in (3, 4):
        raise ValueError(f"expect_sections must be 0, 3 or 4, got {expect}")
    starts = _section_starts(think)
    for num, title, _, _ in _SECTIONS[:expect]:
        if num not in starts:
            return f"missing section {num} ({title})"
    if expect == 3 and 4 in starts:
        return "unexpected section 4 (self-reflection validation) in a no-reflection chain"
    order = sorted(starts, key=starts.__getitem__)
    for a, b in zip(order, order[1:], strict=False):
        if a > b:
            return (
                f"sections out of order: {a} ({_SECTIONS[a - 1][1]}) before "
                f"{b} ({_SECTIONS[b - 1][1]})"
            )
    return ""


def _motion_text(think: str, expect: int) -> str:
    """Section 2 (to the next section's header), or the whole chain without structure."""
    starts = _section_starts(think) if expect else {}
    if 2 not in starts:
        return think
    later = [p for p in starts.values() if p > starts[2]]
    return think[starts[2] : min(later) if later else len(think)]


# ----------------------------------------------------------------------------- facts


@dataclass(frozen=True)
class _Facts:
    """What a chain's numbers are checked against."""

    sample: Sample
    d: int
    tol: float
    scene: Scene
    motion: Motion
    plan: Plan
    motion_text: str
    stated: dict[str, float | None]  # the chain's averages, v0 and v_pred

    def inputs(self) -> list[tuple[float, float, float]]:
        """(v0, ax, ay) as the sample prints them (first), and as the chain states them."""
        mo = self.motion

        def both(fact: float, key: str) -> tuple[float, ...]:
            stated = self.stated[key]
            return tuple(dict.fromkeys((fact, fact if stated is None else stated)))

        return list(
            itertools.product(both(mo.v0, "v0"), both(mo.ax_avg, "ax"), both(mo.ay_avg, "ay"))
        )

    def position(self, t: float, axis: int) -> tuple[float, ...]:
        """The constant-acceleration x (axis 0) or y (1) after ``t`` s, per ``inputs``."""
        return tuple(const_accel(v0, ax, ay, t)[axis] for v0, ax, ay in self.inputs())


def _facts(sample: Sample, think: str, expect: int, d: int) -> _Facts:
    text = _motion_text(think, expect)
    return _Facts(
        sample=sample,
        d=d,
        tol=tolerance(d),
        scene=scene(sample),
        motion=motion(sample, d),
        plan=plan(sample, d),
        motion_text=text,
        stated=_stated_averages(text),
    )


def _mismatch(what: str, stated: float, expected: _Expected, f: _Facts) -> str:
    """ "" when ``stated`` is within tolerance of the expected value (or of one of them)."""
    if expected is None:
        return f"{what} stated {fmt(stated, f.d)}, but the sample has none"
    options = expected if isinstance(expected, tuple) else (expected,)
    if any(abs(stated - e) <= f.tol for e in options):
        return ""
    return f"{what} stated {fmt(stated, f.d)}, expected {fmt(options[0], f.d)}"


# ----------------------------------------------------------------------------- motion


def _check_motion(f: _Facts) -> str:
    reason = _check_states(f.sample, f.motion_text, f.tol, f.d)
    if reason:
        return reason
    st, mo = f.stated, f.motion
    if st["ax"] is None or st["ay"] is None:
        return "motion modeling states no average acceleration (ax_avg, ay_avg)"
    # Averages against the exact mean of the printed values, so either rounding passes.
    for key, what, mean in (
        ("ax", "average acceleration ax", mo.ax_mean),
        ("ay", "average acceleration ay", mo.ay_mean),
    ):
        if abs(st[key] - mean) > f.tol:  # type: ignore[operator]
            return f"{what} stated {fmt(st[key], f.d)}, computed {fmt(mean, f.d)}"
    if st["v_pred"] is not None:
        preds = [max(0.0, v0 + ax * WAYPOINT_DT) for v0, ax, _ in f.inputs()]
        if all(abs(st["v_pred"] - p) > f.tol for p in preds):
            return f"predicted speed v_pred stated {fmt(st['v_pred'], f.d)}, computed {fmt(preds[0], f.d)}"
    return _check_sums(f)


def _check_sums(f: _Facts) -> str:
    """``ax_avg = (a1 + a2 - a3)/n = ...``: the terms are the printed history values."""
    for m in _SUM.finditer(f.motion_text):
        axis = m.group(1)
        terms = [float(t) for t in _NUM_RE.findall(re.sub(r"\s+", "", m.group(2)))]
        values = f.motion.ax if axis == "ax" else f.motion.ay
        reason = _mismatch(f"{axis}_avg count", float(m.group(3)), float(len(values)), f)
        if reason:
            return reason
        if len(terms) != len(values):
            return f"{axis}_avg sums {len(terms)} terms, the history has {len(values)}"
        for k, (term, value) in enumerate(zip(terms, values, strict=True), start=1):
            reason = _mismatch(f"{axis}_avg term {k}", term, value, f)
            if reason:
                return reason
    return ""


def _after_last_equals(text: str) -> float | None:
    """The result of ``name = expr = ... = RESULT``: the first number after the last '='."""
    m = _NUM_RE.search(text.rsplit("=", 1)[-1])
    return float(m.group()) if m else None


def _stated_averages(text: str) -> dict[str, float | None]:
    out: dict[str, float | None] = {"ax": None, "ay": None, "v0": None, "v_pred": None}
    m = _A_AVG.search(text)
    if m:
        out["ax"], out["ay"] = float(m.group(1)), float(m.group(2))
    for key, name in (("ax", _AX_AVG), ("ay", _AY_AVG), ("v_pred", r"\bv_pred")):
        m = re.search(rf"{name}\s*=([^\n;]*)", text)
        if m:
            out[key] = _after_last_equals(m.group(1))
    m = _V0.search(text)
    if m:
        out["v0"] = float(m.group(1))
    return out


def _check_states(sample: Sample, text: str, tol: float, d: int) -> str:
    """Each line quoting both a speed ``v=`` and an acceleration ``a=(ax, ay)`` is a
    past state: it must match the history point its label names (or, unlabelled,
    the next one in order)."""
    hist, seq = sample.history, 0
    for line in text.splitlines():
        v, a = _V.search(line), _A.search(line)
        if v is None or a is None:
            continue
        idx, label = _state_index(line, seq, sample)
        if idx is None:
            return f"past state {label} is not in the history"
        seq = idx + 1
        s = hist[idx]
        stated = [("v", float(v.group(1)), s.speed)]
        stated += [("ax", float(a.group(1)), s.accel[0]), ("ay", float(a.group(2)), s.accel[1])]
        pos = _POS.search(line)
        if pos:
            stated += [("x", float(pos.group(1)), s.x), ("y", float(pos.group(2)), s.y)]
        for name, value, true in stated:
            if abs(value - true) > tol:
                return f"past state {label}: {name} stated {fmt(value, d)}, history {fmt(true, d)}"
    return ""


def _state_index(line: str, seq: int, sample: Sample) -> tuple[int | None, str]:
    hist = sample.history
    m = _LABEL_S.search(line)
    if m:
        t = float(m.group(1))
        best = min(range(len(hist)), key=lambda i: abs(hist[i].t - t))
        return (best if abs(hist[best].t - t) <= _T_MATCH else None), f"t{m.group(1)}s"
    m = _LABEL_K.search(line)
    if m:
        k = int(m.group(1))
        return (k - 1 if 1 <= k <= len(hist) else None), f"t_{k}"
    return (seq if seq < len(hist) else None), f"#{seq + 1}"


# ----------------------------------------------------------------------------- claims

_Group = tuple[str, Callable[[_Facts], _Expected]]


def _claim(pattern: str, *groups: _Group) -> tuple[re.Pattern[str], tuple[_Group, ...]]:
    r"""A phrase whose k-th number (group k) names the k-th value of ``groups``.

    In ``pattern`` a space is optional whitespace, NUM a number and SIGNED a number
    after a spaced sign (``- 0.45``); write ``\s+`` where words must be apart.
    """
    regex = pattern.replace(" ", r"\s*").replace("SIGNED", rf"([-+]\s*{NUM})")
    return re.compile(regex.replace("NUM", f"({NUM})"), re.I), groups


def _margin(f: _Facts) -> float | None:
    lead = lead_position(f.scene)
    return None if lead is None else lead - f.plan.x_end


_DT: _Group = ("dt", lambda f: WAYPOINT_DT)
_HORIZON: _Group = ("horizon", lambda f: HORIZON_S)
_X_END: _Group = ("plan end x", lambda f: f.plan.x_end)
_V_END: _Group = ("final speed", lambda f: f.plan.v_end)
_PATH: _Group = ("path length", lambda f: f.plan.path_length)
_AVG_SPEED: _Group = ("average speed", lambda f: f.plan.avg_speed)
_LEAD_GAP: _Group = ("lead gap", lambda f: f.scene.lead_gap)
_V0_GROUP: _Group = ("v0", lambda f: f.sample.speed)

# Each phrase is one the template writes (template.py), in the order it writes them.
_CLAIMS = (
    _claim(
        r"steering(?:\s+wheel)?\s+angle [:=] NUM rad",
        ("steering angle", lambda f: f.sample.current.steering),
    ),
    _claim(r"obstacles\s+ahead: a\s+(?:car|road\s+user)\s+NUM m\s+ahead", _LEAD_GAP),
    _claim(r"\bahead, moving\s+at\s+NUM m/s", ("lead speed", lambda f: f.scene.lead_speed)),
    _claim(
        r"pedestrian\s+crossing\s+the\s+road\s+NUM m\s+ahead",
        ("pedestrian distance", lambda f: f.scene.pedestrian_distance),
    ),
    _claim(
        r"light\s+detected\s+NUM m\s+ahead", ("light distance", lambda f: f.scene.light_distance)
    ),
    _claim(
        r"\b(?:the|with)\s+NUM\s+(?:past\s+)?time\s+points",
        ("past time points", lambda f: float(f.motion.n)),
    ),
    _claim(r"\bv_?0 = NUM", _V0_GROUP),
    _claim(
        r"\bv_pred = v0 \+ ax_avg \* dt = NUM SIGNED \* NUM =",
        _V0_GROUP,
        ("v_pred's ax_avg", lambda f: tuple(ax for _, ax, _ in f.inputs())),
        _DT,
    ),
    _claim(
        r"\bx\(t \+ NUM s?\) = v0 \* dt \+ 0\.5 \* ax_avg \* dt \^ 2 = NUM",
        _DT,
        ("x(t+dt)", lambda f: f.position(WAYPOINT_DT, 0)),
    ),
    _claim(
        r"\by\(t \+ NUM s?\) = 0\.5 \* ay_avg \* dt \^ 2 = NUM",
        _DT,
        ("y(t+dt)", lambda f: f.position(WAYPOINT_DT, 1)),
    ),
    _claim(
        r"holding\s+this\s+acceleration\s+for\s+NUM s\s+gives\s+x = NUM m, y = NUM",
        _HORIZON,
        ("x at 3 s", lambda f: f.position(HORIZON_S, 0)),
        ("y at 3 s", lambda f: f.position(HORIZON_S, 1)),
    ),
    _claim(r"drifts\s+NUM m\s+sideways", ("drift at 3 s", lambda f: f.position(HORIZON_S, 1))),
    _claim(r"path\s+ends\s+NUM m\s+to\s+the", ("plan end y", lambda f: f.plan.y_end)),
    _claim(r"plan\s+slows\s+to\s+NUM m/s", _V_END),
    _claim(
        r"plan\s+ends\s+at\s+NUM m, (?:past|before)\s+the\s+light\s+at\s+NUM m",
        _X_END,
        ("light distance", lambda f: f.scene.light_distance),
    ),
    _claim(
        r"plan\s+ends\s+at\s+NUM m, (?:past|before)\s+the\s+crossing\s+at\s+NUM m",
        _X_END,
        ("pedestrian distance", lambda f: f.scene.pedestrian_distance),
    ),
    _claim(
        r"in\s+NUM s\s+the\s+car\s+ahead\s+moves\s+to\s+NUM m\s+and\s+I\s+reach\s+NUM m, a\s+margin\s+of\s+NUM m",
        _HORIZON,
        ("lead position at 3 s", lambda f: lead_position(f.scene)),
        _X_END,
        ("margin to the lead", _margin),
    ),
    _claim(
        r"closest\s+road\s+user\s+stays\s+NUM m",
        ("closest road user", lambda f: f.plan.closest_agent),
    ),
    _claim(r"conclusion: (?:reduce\s+speed\s+to|accelerate\s+to|keep\s+about)\s+NUM m/s", _V_END),
    _claim(
        r"final\s+position \( x = NUM , y = NUM \)", _X_END, ("plan end y", lambda f: f.plan.y_end)
    ),
    _claim(r"lies\s+NUM m\s+along\s+the\s+path", _PATH),
    _claim(r"average\s+speed\s+of\s+NUM / NUM = NUM", _PATH, _HORIZON, _AVG_SPEED),
    _claim(
        r"acceleration\s+of\s+NUM \* \( NUM - NUM \* NUM \) / NUM \^ 2 = NUM",
        ("factor 2", lambda f: 2.0),
        _PATH,
        _V0_GROUP,
        _HORIZON,
        _HORIZON,
        ("needed acceleration", lambda f: f.plan.accel_needed),
    ),
    _claim(
        r"peaks\s+at\s+NUM m/s\^2\s+in\s+magnitude",
        ("history peak |ax|", lambda f: f.motion.ax_peak),
    ),
    _claim(r"manages\s+at\s+most\s+NUM m/s\^2", ("acceleration limit", lambda f: MAX_ACCEL)),
    _claim(r"manages\s+braking\s+up\s+to\s+NUM m/s\^2", ("braking limit", lambda f: MAX_BRAKE)),
    # the brief styles (template._brief), with their step labels or without them
    _claim(r"\bcmd\s+\w+,[^\n]*?,\s+lead\s+NUM", _LEAD_GAP),
    _claim(r"(?:\blogic:|\.)\s+(?:slow\s+to|speed\s+up\s+to|keep)\s+NUM", _V_END),
    _claim(r"(?:\bcheck:|\.)\s+NUM\s+(?:ok|hard)\b", _AVG_SPEED),
)


def _check_claims(think: str, f: _Facts) -> str:
    for pattern, groups in _CLAIMS:
        for m in pattern.finditer(think):
            for k, (what, expected) in enumerate(groups, start=1):
                reason = _mismatch(what, float(re.sub(r"\s+", "", m.group(k))), expected(f), f)
                if reason:
                    return reason
    for m in _RESTATED.finditer(think):
        pts = np.asarray(_NUM_RE.findall(m.group(1)), dtype=np.float64).reshape(-1, 2)
        reason = _check_points(f.sample, pts, "restated trajectory", f.tol, f.d)
        if reason:
            return reason
    return ""


def expected_sections(style: str) -> int:
    """The ``expect_sections`` that goes with a template style."""
    return {
        "full": 4, "brief": 4, "no_reflection": 3, "no_structure": 0,
        "brief_no_reflection": 3, "brief_no_structure": 0,
    }[style]  # fmt: skip
