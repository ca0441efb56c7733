"""The rules validator: every number a chain states is checked against the sample.

A chain that quotes a wrong speed or a wrong average teaches the model to invent
numbers, so one such error rejects the chain, with the reason. Values are
compared within half a unit of the last printed decimal.
"""

from __future__ import annotations

import re

import numpy as np

from r2dist.data.cot.facts import motion
from r2dist.data.prompts import fmt, parse_response
from r2dist.data.schema import NUM_WAYPOINTS, WAYPOINT_DT, Sample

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
_T_MATCH = 0.051  # s: a printed time label (1 decimal) names the nearest history point


def validate_cot_rules(
    sample: Sample, response: str, decimals: int = 2, expect_sections: int = 4
) -> tuple[bool, str]:
    """(ok, reason) for a full response ``<think>...</think><answer>...</answer>``.

    ``expect_sections``: 4 (full), 3 (no reflection: section 4 must be absent) or
    0 (no structure: not checked). Brief chains use ``obs: calc: logic: check:``.
    """
    parsed = parse_response(response)
    if parsed is None:
        return False, "not in the answer format <think>...</think><answer>(x, y), ...</answer>"
    think, pts = parsed
    tol = 0.5 * 10.0**-decimals + 1e-9
    for check in (
        lambda: _check_answer(sample, pts, tol, decimals),
        lambda: _check_sections(think, expect_sections),
        lambda: _check_motion(sample, _motion_text(think, expect_sections), tol, decimals),
    ):
        reason = check()
        if reason:
            return False, reason
    return True, "ok"


def check_answer(sample: Sample, response: str, decimals: int = 2) -> str:
    """ "" when the response is in the answer format with the target waypoints, else why not."""
    parsed = parse_response(response)
    if parsed is None:
        return "not in the answer format <think>...</think><answer>(x, y), ...</answer>"
    return _check_answer(sample, parsed[1], 0.5 * 10.0**-decimals + 1e-9, decimals)


def _check_answer(sample: Sample, pts: np.ndarray, tol: float, d: int) -> str:
    if len(pts) != NUM_WAYPOINTS:
        return f"answer has {len(pts)} waypoints, expected {NUM_WAYPOINTS}"
    err = np.abs(pts - np.asarray(sample.future))
    if err.max() > tol:
        k, c = np.unravel_index(int(err.argmax()), err.shape)
        return (
            f"final answer waypoint {k + 1} {'xy'[c]} stated {fmt(pts[k, c], d)}, "
            f"target {fmt(sample.future[k, c], d)}"
        )
    return ""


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


def _check_motion(sample: Sample, text: str, tol: float, d: int) -> str:
    mo = motion(sample, d)
    reason = _check_states(sample, text, tol, d)
    if reason:
        return reason
    stated = _stated_averages(text)
    if stated["ax"] is None or stated["ay"] is None:
        return "motion modeling states no average acceleration (ax_avg, ay_avg)"
    # Averages against the exact mean of the printed values; the prediction against
    # the chain's own (already checked) average, so either rounding passes.
    v0 = mo.v0 if stated["v0"] is None else stated["v0"]
    computed = {
        "ax": mo.ax_mean,
        "ay": mo.ay_mean,
        "v0": sample.speed,
        "v_pred": max(0.0, v0 + stated["ax"] * WAYPOINT_DT),
    }
    for key, what in (
        ("ax", "average acceleration ax"),
        ("ay", "average acceleration ay"),
        ("v0", "current speed v0"),
        ("v_pred", "predicted speed v_pred"),
    ):
        value = stated[key]
        if value is not None and abs(value - computed[key]) > tol:
            return f"{what} stated {fmt(value, d)}, computed {fmt(computed[key], d)}"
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


def expected_sections(style: str) -> int:
    """The ``expect_sections`` that goes with a template style."""
    return {"full": 4, "brief": 4, "no_reflection": 3, "no_structure": 0}[style]
