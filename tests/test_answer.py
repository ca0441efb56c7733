"""Answer parsing (r2dist.driving.answer): strict format, lenient reading, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from reward_oracle import parse_one

from r2dist.data.prompts import format_response
from r2dist.driving.answer import (
    LENIENT_BODY_MAX,
    parse_answer,
    parse_answers,
    parse_responses,
)

BODY = "(1.00, 0.00), (2.00, 0.10), (3.00, 0.25), (4.00, 0.45), (5.00, 0.70), (6.00, 1.00)"
EXPECTED = np.array([[1, 0], [2, 0.1], [3, 0.25], [4, 0.45], [5, 0.7], [6, 1.0]])
GOOD = f"<think>lead car ahead, keep lane</think><answer>{BODY}</answer>"


def both(text: str) -> tuple[np.ndarray | None, np.ndarray | None]:
    return parse_answer(text, strict=True), parse_answer(text, strict=False)


@pytest.mark.parametrize(
    "text",
    [
        GOOD,
        f"  \n{GOOD}\n\n",  # surrounding whitespace
        f"<think>a</think>\n<answer>{BODY}</answer>",  # blank line between the blocks
        f"<think></think><answer>{BODY}</answer>",  # empty reasoning
        f"<think>v < 5 m/s, so a <= 1</think><answer>{BODY}</answer>",  # '<' is not a tag
        "<think>x</think><answer>( 1 ,0),(2.,\n.1),(+3,0.25) ,(4.000,0.45),(5,.7),(6,1.)</answer>",
    ],
)
def test_strict_accepts_the_format(text: str) -> None:
    strict, lenient = both(text)
    np.testing.assert_allclose(strict, EXPECTED)
    np.testing.assert_array_equal(strict, lenient)
    assert strict.dtype == np.float64 and strict.shape == (6, 2)


@pytest.mark.parametrize(
    "text",
    [
        f"<answer>{BODY}</answer>",  # no think block
        f"{GOOD} Hope this helps.",  # text after the answer
        f"Sure! {GOOD}",  # text before
        f"<think>a</think>so<answer>{BODY}</answer>",  # text between the blocks
        f"<think>I'll write <answer> later</think><answer>{BODY}</answer>",  # tag in reasoning
        f"<think>a</think></think><answer>{BODY}</answer>",  # closed twice
        f"<think>a</think><answer>{BODY.replace('(', '[').replace(')', ']')}</answer>",
        f"<think>a</think><answer>{BODY}, (7.00, 1.30)</answer>",  # 7 waypoints
    ],
)
def test_strict_rejects_but_lenient_reads(text: str) -> None:
    strict, lenient = both(text)
    assert strict is None
    np.testing.assert_allclose(lenient, EXPECTED)


@pytest.mark.parametrize(
    "text",
    [
        "",
        "no tags at all (1, 2), (3, 4), (5, 6), (7, 8), (9, 10), (11, 12)",
        f"<think>a</think><answer>{BODY}",  # truncated: no closing tag
        f"<think>a</think><answer>{BODY.rsplit(', (', 1)[0]}</answer>",  # 5 waypoints
        "<think>a</think><answer>(1e1, 0), (2, 0), (3, 0), (4, 0), (5, 0), (6, 0)</answer>",
        "<think>a</think><answer>(nan, 0), (2, 0), (3, 0), (4, 0), (5, 0), (6, 0)</answer>",
        "<think>a</think><answer>(inf, 0), (2, 0), (3, 0), (4, 0), (5, 0), (6, 0)</answer>",
        "<think>a</think><answer>(١, 0), (2, 0), (3, 0), (4, 0), (5, 0), (6, 0)</answer>",
        "<think>a</think><answer>(- 1, 0), (2, 0), (3, 0), (4, 0), (5, 0), (6, 0)</answer>",
        "<think>a</think><answer>(1000.01, 0), (2, 0), (3, 0), (4, 0), (5, 0), (6, 0)</answer>",
        "<think>a</think><answer>("
        + "9" * 400
        + ", 0), (2, 0), (3, 0), (4, 0), (5, 0), (6, 0)</answer>",
        # the last answer counts, and this one has no waypoints
        f"<think>a</think><answer>{BODY}</answer> or maybe <answer>stop</answer>",
    ],
)
def test_invalid_answers(text: str) -> None:
    assert both(text) == (None, None)


def test_limits_are_inclusive_and_last_answer_wins() -> None:
    edge = "<think>a</think><answer>(1000, -1000), (2, 0), (3, 0), (4, 0), (5, 0), (6, 0)</answer>"
    assert parse_answer(edge, strict=True)[0].tolist() == [1000.0, -1000.0]
    second = f"<answer>(9, 9)</answer> then <answer>{BODY}</answer>"
    np.testing.assert_allclose(parse_answer(second, strict=False), EXPECTED)


def test_lenient_window_is_capped() -> None:
    pad = " " * (LENIENT_BODY_MAX - len(BODY))
    inside = f"<answer>{BODY}{pad}</answer>"  # body exactly LENIENT_BODY_MAX long
    assert parse_answer(inside, strict=False) is not None
    assert parse_answer(inside.replace(pad, pad + " "), strict=False) is None


def test_batch_matches_single_and_rejects_non_strings() -> None:
    texts = [GOOD, f"<answer>{BODY}</answer>", "junk", None, 3.5, GOOD + "!"]
    traj, valid, strict = parse_responses(texts)  # type: ignore[arg-type]
    assert valid.tolist() == [True, True, False, False, False, True]
    assert strict.tolist() == [True, False, False, False, False, False]
    assert np.isnan(traj[~valid]).all() and traj.shape == (6, 6, 2)
    for mode in (True, False):
        t, v = parse_answers(texts, strict=mode)  # type: ignore[arg-type]
        for i, text in enumerate(texts):
            one = parse_answer(text, strict=mode)  # type: ignore[arg-type]
            assert v[i] == (one is not None)
            if one is not None:
                np.testing.assert_array_equal(t[i], one)
    assert parse_responses([])[0].shape == (0, 6, 2)


@pytest.mark.parametrize(
    "text",
    [
        "(" * 1_000_000,
        "<answer>" + "([" * 500_000 + "</answer>",
        "<think>" + "<" * 1_000_000 + f"</think><answer>{BODY}</answer>",
        "<think>" + "<answer>" * 100_000 + f"</think><answer>{BODY}</answer>",
        "<answer>(" + "1" * 1_000_000 + ", 2)</answer>",
        "<answer>" + "(1, 2), " * 100_000 + "</answer>",
        " " * 1_000_000 + GOOD + " " * 1_000_000,
    ],
)
def test_megabyte_inputs_terminate(text: str) -> None:
    # No timing assertion (tools/bench_reward.py measures speed); a catastrophic
    # regex would make this test hang instead of finishing in milliseconds.
    parse_answers([text], strict=True)
    parse_answers([text], strict=False)


# --------------------------------------------------------------------------- properties

_CHARS = "()[],.+-0123456789 \n\tabe<>/"
_TOKENS = ["<think>", "</think>", "<answer>", "</answer>", "(", ")", "[", "]", ", ", ".", "-"]
grammar_text = st.lists(
    st.one_of(st.sampled_from(_TOKENS), st.text(alphabet=_CHARS, max_size=6)), max_size=40
).map("".join)
waypoints = st.lists(
    st.tuples(*[st.floats(-1200, 1200, allow_nan=False)] * 2), min_size=6, max_size=6
).map(np.array)


def _mutations(text: str, cut: int, insert: str) -> list[str]:
    cut = cut % (len(text) + 1)
    return [text, text[:cut], text[:cut] + insert + text[cut:], text[cut:] + text[:cut]]


@settings(max_examples=300, deadline=None)
@given(grammar_text)
def test_parser_matches_the_reference_on_grammar_noise(text: str) -> None:
    for strict in (True, False):
        fast, ref = parse_answer(text, strict=strict), parse_one(text, strict=strict)
        assert (fast is None) == (ref is None), (strict, text)
        if fast is not None:
            assert fast.tolist() == [list(p) for p in ref]


@settings(max_examples=200, deadline=None)
@given(waypoints, st.integers(0, 10_000), st.sampled_from(_TOKENS + ["1", " ", "x", "<"]))
def test_parser_matches_the_reference_near_valid_answers(pts, cut, insert) -> None:
    for text in _mutations(format_response("think", pts, 2), cut, insert):
        for strict in (True, False):
            fast, ref = parse_answer(text, strict=strict), parse_one(text, strict=strict)
            assert (fast is None) == (ref is None), (strict, text)
            if fast is not None:
                assert fast.tolist() == [list(p) for p in ref]


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=300))
def test_strict_implies_lenient_with_the_same_values(text: str) -> None:
    strict, lenient = both(text)
    if strict is not None:
        np.testing.assert_array_equal(strict, lenient)


@settings(max_examples=100, deadline=None)
@given(waypoints)
def test_formatted_answers_round_trip(pts: np.ndarray) -> None:
    parsed = parse_answer(format_response("ok", pts, 2), strict=True)
    rounded = np.round(pts, 2)
    if (np.abs(rounded) <= 1000).all():
        np.testing.assert_allclose(parsed, rounded, atol=1e-9)
    else:
        assert parsed is None
