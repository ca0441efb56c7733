"""Read the 6 planned waypoints out of a model response (docs/method.md §1, §4).

Two readings of the same text:

- **strict** (the format reward): after stripping surrounding whitespace the
  whole response is ``<think>R</think><answer>(x1, y1), ..., (x6, y6)</answer>``
  with whitespace allowed between the two blocks and around numbers and
  commas; each tag occurs exactly once (so R holds none of them); numbers are
  plain decimals (``-1``, ``2.``, ``.5``, ``+3.25``; no exponent).
- **lenient** (the accuracy terms and metrics): take the *last* ``<answer>``,
  the first ``</answer>`` after it, and the first 6 pairs ``(x, y)`` or
  ``[x, y]`` inside; fewer than 6 pairs or no closing tag fail.

Both fail on a non-finite value or one with |v| > 1000 m. A strict answer is
always lenient-valid with the same values.

Why it is written this way: a policy under RL will emit anything, and the
parser runs on every sampled response. Only ``str.find``-family calls and a
blank-run regex (``[ \t...]*``) touch text outside the answer; the number
regexes run on a bounded window (the answer body, at most
``LENIENT_BODY_MAX`` characters) and have no nested unbounded quantifiers,
so time is linear in the input (a 1 MB response parses in milliseconds).
"""

from __future__ import annotations

import re
from collections.abc import Sequence

import numpy as np

from r2dist.driving.kinematics import NUM_WAYPOINTS

MAX_ABS = 1000.0  # metres; larger values are not a plan
STRICT_BODY_MAX = 1024  # characters between the answer tags for a strict answer
LENIENT_BODY_MAX = 4096  # the search window after the last <answer>
WHITESPACE = " \t\n\r\f\v"

THINK_OPEN, THINK_CLOSE = "<think>", "</think>"
ANSWER_OPEN, ANSWER_CLOSE = "<answer>", "</answer>"

_TAGS = (THINK_OPEN, THINK_CLOSE, ANSWER_OPEN, ANSWER_CLOSE)
_MAX_ANGLES = 64  # '<' characters checked one by one before a plain search per tag

_W = r"[ \t\n\r\f\v]*"
_NUM = r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)"
_STRICT_PAIR = rf"\({_W}{_NUM}{_W},{_W}{_NUM}{_W}\)"
_STRICT_BODY = re.compile(_W + f"{_W},{_W}".join([_STRICT_PAIR] * NUM_WAYPOINTS) + _W)
_LENIENT_PAIR = re.compile(rf"[(\[]{_W}({_NUM}){_W},{_W}({_NUM}){_W}[)\]]")
_SPACE = re.compile(_W)


def _answer_span(text: str) -> tuple[int, int] | None:
    """(start, end) of the last answer body, or None without a closing tag in the window."""
    i = text.rfind(ANSWER_OPEN)
    if i < 0:
        return None
    start = i + len(ANSWER_OPEN)
    end = text.find(ANSWER_CLOSE, start, start + LENIENT_BODY_MAX + len(ANSWER_CLOSE))
    return None if end < 0 else (start, end)


def _has_tag(text: str, lo: int, hi: int) -> bool:
    """Whether text[lo:hi] contains any of the four tags.

    Reasoning rarely contains '<', so one memchr-speed ``find`` usually
    settles it; past ``_MAX_ANGLES`` of them, one search per tag keeps the
    time linear.
    """
    i = text.find("<", lo, hi)
    for _ in range(_MAX_ANGLES):
        if i < 0:
            return False
        if text.startswith(_TAGS, i, hi):
            return True
        i = text.find("<", i + 1, hi)
    return i >= 0 and any(text.find(tag, i, hi) >= 0 for tag in _TAGS)


def _strict_frame(text: str, start: int, end: int) -> bool:
    """Whether the text around a strict body [start, end) is exactly the strict frame.

    The body holds no '<', the answer tag is the last one and the closing
    tag the first after it, so it is enough that the text before
    ``<think>`` and after ``</answer>`` is blank, the last ``</think>`` is
    followed by blanks up to ``<answer>``, and the reasoning holds no tag.
    """
    k = _SPACE.match(text).end()
    if not text.startswith(THINK_OPEN, k):
        return False
    reason, open_at = k + len(THINK_OPEN), start - len(ANSWER_OPEN)
    close = text.rfind(THINK_CLOSE, reason, open_at)
    if close < 0 or _SPACE.fullmatch(text, close + len(THINK_CLOSE), open_at) is None:
        return False
    if _SPACE.fullmatch(text, end + len(ANSWER_CLOSE)) is None:
        return False
    return not _has_tag(text, reason, close)


def _scan(text: str) -> tuple[str | None, bool]:
    """The 12 numbers of the lenient reading as comma-separated text (or None),
    and whether the response is in the strict format.

    Numbers stay text so a batch converts them in one ``np.fromstring`` call;
    values are range-checked by the caller.
    """
    span = _answer_span(text)
    if span is None:
        return None, False
    start, end = span
    if end - start <= STRICT_BODY_MAX and _STRICT_BODY.fullmatch(text, start, end) is not None:
        numbers = text[start:end].replace("(", "").replace(")", "")
        return numbers, _strict_frame(text, start, end)
    found: list[str] = []
    for m in _LENIENT_PAIR.finditer(text, start, end):
        found += m.groups()
        if len(found) == 2 * NUM_WAYPOINTS:
            return ",".join(found), False
    return None, False


def _to_floats(numbers: list[str]) -> np.ndarray:
    """[R, 12] floats from R comma-separated rows of 12 validated decimals."""
    k = 2 * NUM_WAYPOINTS
    if not numbers:
        return np.zeros((0, k))
    try:
        flat = np.fromstring(",".join(numbers), dtype=np.float64, sep=",")
    except ValueError:
        flat = np.zeros(0)
    if flat.size != k * len(numbers):  # not expected after validation; stay exact anyway
        flat = np.array([float(v) for row in numbers for v in row.split(",")])
    return flat.reshape(len(numbers), k)


def _in_range(values: np.ndarray) -> np.ndarray:
    """Rows of ``values`` [..., K] that are all finite with |v| <= MAX_ABS (NaN compares False)."""
    return (np.abs(values) <= MAX_ABS).all(axis=-1)


def parse_answer(text: str, strict: bool) -> np.ndarray | None:
    """The [6, 2] float64 waypoints of one response, or None when it does not parse."""
    if not isinstance(text, str):
        return None
    numbers, strict_ok = _scan(text)
    if numbers is None or (strict and not strict_ok):
        return None
    values = _to_floats([numbers])[0]
    return values.reshape(NUM_WAYPOINTS, 2) if _in_range(values) else None


def strict_response(text: str) -> tuple[str, np.ndarray] | None:
    """(reasoning, waypoints [6, 2]) of a response in the strict format, else None.

    The CoT builder and its validator read their targets with this, so a kept SFT
    target is exactly what the format reward scores 1.
    """
    pts = parse_answer(text, strict=True)
    if pts is None:
        return None
    # The strict frame: blanks, <think>, reasoning, the only </think>, blanks, <answer>...
    start = text.index(THINK_OPEN) + len(THINK_OPEN)
    return text[start : text.index(THINK_CLOSE)], pts


def parse_responses(texts: Sequence[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Both readings of a batch in one pass.

    Returns ``traj`` [B, 6, 2] float64 (lenient values, NaN rows where
    invalid), ``valid`` [B] bool (lenient) and ``strict`` [B] bool (format).
    Non-strings are invalid.
    """
    b = len(texts)
    rows: list[int] = []
    numbers: list[str] = []
    strict = np.zeros(b, dtype=bool)
    for i, text in enumerate(texts):
        if not isinstance(text, str):
            continue
        found, ok = _scan(text)
        if found is not None:
            rows.append(i)
            numbers.append(found)
            strict[i] = ok
    flat = np.full((b, 2 * NUM_WAYPOINTS), np.nan)
    flat[rows] = _to_floats(numbers)
    valid = _in_range(flat)
    flat[~valid] = np.nan
    return flat.reshape(b, NUM_WAYPOINTS, 2), valid, strict & valid


def parse_answers(texts: Sequence[str], strict: bool) -> tuple[np.ndarray, np.ndarray]:
    """Batch ``parse_answer``: ``traj`` [B, 6, 2] float64 with NaN rows, ``valid`` [B] bool."""
    traj, valid, strict_ok = parse_responses(texts)
    if strict:
        traj[~strict_ok] = np.nan
        valid = strict_ok
    return traj, valid
