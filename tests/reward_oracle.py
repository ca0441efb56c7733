"""The reward of one response in plain Python: the oracle for ``r2dist.rewards.physics``
(tests/test_rewards.py, tests/test_answer.py) and the baseline of tools/bench_reward.py.

Written independently of the vectorised path, so it lives with the tests and not in
the package: the answer text is read by a small hand tokenizer instead of regexes,
and the kinematics are loops over waypoints with ``math``. The grammar and formulas
are those documented in ``r2dist.driving.answer``, ``r2dist.rewards.physics`` and
``r2dist.rewards.terms``. The term list and default weights are the registry's
(``TERMS``); the formulas of the paper's four terms are written out here, and a term
registered since is taken from its own function (its own test checks it).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from r2dist.config import RewardConfig
from r2dist.driving.answer import (
    ANSWER_CLOSE,
    ANSWER_OPEN,
    LENIENT_BODY_MAX,
    MAX_ABS,
    STRICT_BODY_MAX,
    THINK_CLOSE,
    THINK_OPEN,
    WHITESPACE,
)
from r2dist.driving.kinematics import NUM_WAYPOINTS as N
from r2dist.driving.kinematics import WAYPOINT_DT as DT
from r2dist.rewards.physics import kinematics
from r2dist.rewards.terms import PENALTY, TERMS

Point = tuple[float, float]
_DIGITS = "0123456789"


def _number_end(s: str, i: int) -> int:
    """End of a plain decimal starting at ``i`` (``i`` itself when there is none)."""
    j = i + 1 if s[i] in "+-" else i
    k = j
    while k < len(s) and s[k] in _DIGITS:
        k += 1
    if k > j:  # digits, then an optional fraction
        if k < len(s) and s[k] == ".":
            k += 1
            while k < len(s) and s[k] in _DIGITS:
                k += 1
        return k
    if k < len(s) and s[k] == "." and k + 1 < len(s) and s[k + 1] in _DIGITS:
        k += 1
        while k < len(s) and s[k] in _DIGITS:
            k += 1
        return k
    return i


def _tokens(body: str) -> list[tuple[str, str]]:
    """(kind, text) tokens: open, close, comma, num, other; whitespace skipped."""
    out, i = [], 0
    while i < len(body):
        c = body[i]
        if c in WHITESPACE:
            i += 1
            continue
        kind = {"(": "open", "[": "open", ")": "close", "]": "close", ",": "comma"}.get(c)
        if kind is not None:
            out.append((kind, c))
            i += 1
            continue
        j = _number_end(body, i)
        if j > i:
            out.append(("num", body[i:j]))
            i = j
        else:
            out.append(("other", c))
            i += 1
    return out


def _pairs(tokens: list[tuple[str, str]]) -> list[Point]:
    """Non-overlapping ``open num comma num close`` runs, left to right."""
    shape = ("open", "num", "comma", "num", "close")
    out, i = [], 0
    while i + 5 <= len(tokens):
        if tuple(kind for kind, _ in tokens[i : i + 5]) == shape:
            out.append((float(tokens[i + 1][1]), float(tokens[i + 3][1])))
            i += 5
        else:
            i += 1
    return out


def _strict_body(text: str) -> str | None:
    """The answer body when the whole text is in the strict frame, else None."""
    s = text.strip(WHITESPACE)
    if not (s.startswith(THINK_OPEN) and s.endswith(ANSWER_CLOSE)):
        return None
    if any(s.count(tag) != 1 for tag in (THINK_OPEN, THINK_CLOSE, ANSWER_OPEN, ANSWER_CLOSE)):
        return None
    a, b = s.index(THINK_CLOSE), s.index(ANSWER_OPEN)
    if b < a or s[a + len(THINK_CLOSE) : b].strip(WHITESPACE):
        return None
    return s[b + len(ANSWER_OPEN) : -len(ANSWER_CLOSE)]


def _strict_points(body: str) -> list[Point] | None:
    if len(body) > STRICT_BODY_MAX:
        return None
    tokens = _tokens(body)
    shape = ["open", "num", "comma", "num", "close"]
    expected = shape + (["comma"] + shape) * (N - 1)
    if [kind for kind, _ in tokens] != expected or any(t == "[" or t == "]" for _, t in tokens):
        return None
    return _pairs(tokens)


def _lenient_points(text: str) -> list[Point] | None:
    i = text.rfind(ANSWER_OPEN)
    if i < 0:
        return None
    start = i + len(ANSWER_OPEN)
    end = text.find(ANSWER_CLOSE, start)
    if end < 0 or end - start > LENIENT_BODY_MAX:
        return None
    pts = _pairs(_tokens(text[start:end]))
    return pts[:N] if len(pts) >= N else None


def _in_range(pts: list[Point] | None) -> list[Point] | None:
    if pts is None or not all(abs(v) <= MAX_ABS for p in pts for v in p):
        return None
    return pts


def parse_one(text: str, strict: bool) -> list[Point] | None:
    """The 6 waypoints of ``text`` under the strict or lenient reading, or None."""
    if not isinstance(text, str):
        return None
    if strict:
        body = _strict_body(text)
        return None if body is None else _in_range(_strict_points(body))
    return _in_range(_lenient_points(text))


def wrap(a: float) -> float:
    """Angle in (-pi, pi]."""
    r = math.remainder(a, 2.0 * math.pi)
    return r + 2.0 * math.pi if r <= -math.pi else r


def _kinematics(pts: Sequence[Point], cfg: RewardConfig) -> tuple[list[float], list[float]]:
    """Segment speeds and angles (heading or bicycle steering) of one trajectory."""
    v, ang = [], []
    prev_pt, prev_ds, heading, steer = (0.0, 0.0), 0.0, 0.0, 0.0
    for x, y in pts:
        dx, dy = x - prev_pt[0], y - prev_pt[1]
        ds = math.hypot(dx, dy)
        v.append(ds / DT)
        new_heading = math.atan2(dy, dx) if ds >= cfg.heading_eps else heading
        if ds >= cfg.heading_eps:
            # curvature at the vertex the segment starts from: the turn over half of
            # each adjacent segment (the first from the initial tangent, heading 0)
            kappa = wrap(new_heading - heading) / (0.5 * (prev_ds + ds))
            steer = math.atan(cfg.wheelbase * kappa)
        heading = new_heading
        ang.append(steer if cfg.steering == "bicycle" else heading)
        prev_pt, prev_ds = (x, y), ds
    return v, ang


def terms_one(pred: Sequence[Point], gt: Sequence[Point], v0: float, cfg: RewardConfig) -> dict:
    """Every registered term of one trajectory: the four written out here, the rest from
    their registered functions."""
    v, ang = _kinematics(pred, cfg)
    v_gt, ang_gt = _kinematics(gt, cfg)
    r_pos = sum((p[0] - g[0]) ** 2 + (p[1] - g[1]) ** 2 for p, g in zip(pred, gt, strict=True)) / N
    r_ste = sum(wrap(a - b) ** 2 for a, b in zip(ang, ang_gt, strict=True)) / N
    r_vel = sum((a - b) ** 2 for a, b in zip(v, v_gt, strict=True)) / N
    d_ang = sum(wrap(ang[k] - (ang[k - 1] if k else 0.0)) ** 2 for k in range(N)) / N
    d_v = sum((v[k] - (v[k - 1] if k else v0)) ** 2 for k in range(N)) / N
    written = {"pos": r_pos, "ste": r_ste, "vel": r_vel, "tem": d_ang + d_v}
    if set(TERMS) <= set(written):
        return {name: written[name] for name in TERMS}
    k = kinematics(np.array([pred]), np.array([gt]), np.array([v0]), cfg)
    return {
        name: written[name] if name in written else float(TERMS[name].fn(k)[0]) for name in TERMS
    }


def score_one(text: str, target: Sequence[Point], v0: float, cfg: RewardConfig) -> dict:
    """All reward fields of one response (the keys of ``RewardBatch.rows()``)."""
    weights = {name: t.weight for name, t in TERMS.items()} | cfg.weights
    gt = [(float(x), float(y)) for x, y in target]
    pred = parse_one(text, strict=False)
    floor = cfg.neg_floor if cfg.transform == "neg" else 0.0
    if pred is None:
        row = {"valid": False, "format": 0.0, "r_acc": floor}
        row.update(dict.fromkeys((*TERMS, PENALTY)))
    else:
        terms = terms_one(pred, gt, float(v0), cfg)
        p = 0.0
        for name, value in terms.items():
            if weights[name]:
                p += weights[name] * value
        if cfg.transform == "inv":
            r_acc = 1.0 / (1.0 + p)
        elif cfg.transform == "exp":
            r_acc = math.exp(-p)
        else:
            r_acc = max(-p, cfg.neg_floor)
        fmt = 1.0 if parse_one(text, strict=True) is not None else 0.0
        row = {"valid": True, "format": fmt, "r_acc": r_acc, **terms, PENALTY: p}
    row["total"] = row["r_acc"] + (row["format"] if cfg.use_format else 0.0)
    return row
