"""Format + physics rewards (r2dist.rewards): hand cases, properties, terms as data, loader."""

from __future__ import annotations

import dataclasses
import math
import pickle

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from reward_oracle import score_one

from r2dist.config import RewardConfig
from r2dist.data.prompts import format_response
from r2dist.data.schema import EgoState, Sample
from r2dist.driving.answer import parse_answer
from r2dist.driving.kinematics import heading_changes
from r2dist.rewards import RewardBatch, load_reward_fn, score_batch
from r2dist.rewards.physics import check_reward_config
from r2dist.rewards.terms import TERMS

PI = math.pi
# GT: 1 m per 0.5 s straight ahead, so v_gt_k = 2 m/s and theta_gt_k = 0.
GT = np.array([[k, 0.0] for k in range(1, 7)], dtype=np.float64)
# Prediction: the GT except the last point, 1 m to the left: segment 6 = (1, 1).
PRED = GT.copy()
PRED[5] = [6.0, 1.0]


def respond(pts: np.ndarray) -> str:
    return format_response("reasoning", pts, 2)


def score(texts: list[str], cfg: RewardConfig | None = None, v0: float = 2.0) -> RewardBatch:
    n = len(texts)
    return score_batch(texts, np.stack([GT] * n), np.full(n, v0), cfg or RewardConfig())


def test_hand_computed_terms_heading_steering() -> None:
    rb = score([respond(PRED)])
    # r_pos = (0 + 0 + 0 + 0 + 0 + 1^2) / 6
    assert rb.terms["pos"][0] == pytest.approx(1 / 6)
    # theta_6 = atan2(1, 1) = pi/4, all others 0: r_ste = (pi/4)^2 / 6 = 0.1028084
    assert rb.terms["ste"][0] == pytest.approx((PI / 4) ** 2 / 6)
    # v_6 = |(1, 1)| / 0.5 = 2 sqrt(2); r_vel = (2 sqrt(2) - 2)^2 / 6 = 0.1143819
    assert rb.terms["vel"][0] == pytest.approx((2 * math.sqrt(2) - 2) ** 2 / 6)
    # r_tem: heading jumps by pi/4 at k = 6; speed v_0 = 2 = v_1 .. v_5, then +0.828:
    # (pi/4)^2 / 6 + (2 sqrt(2) - 2)^2 / 6 = 0.2171903
    assert rb.terms["tem"][0] == pytest.approx(0.21719029601388748)
    # P = 1/6 + 0.1028084 + 0.1143819 + 0.2171903 = 0.6010473; r_acc = 1 / 1.6010473
    assert rb.terms["penalty"][0] == pytest.approx(0.6010472586944416)
    assert rb.r_acc[0] == pytest.approx(0.6245911821587579)
    assert rb.format[0] == 1.0 and rb.valid[0]
    assert rb.reward[0] == pytest.approx(1.6245911821587579)


def test_transforms_and_weights() -> None:
    p = 0.6010472586944416
    exp = score([respond(PRED)], RewardConfig(transform="exp"))
    assert exp.r_acc[0] == pytest.approx(math.exp(-p))  # 0.5482372
    neg = score([respond(PRED)], RewardConfig(transform="neg"))
    assert neg.r_acc[0] == pytest.approx(-p)
    # weights (0.4, 0.3, 0.2, 0.1): P = 0.4/6 + 0.3*0.1028084 + 0.2*0.1143819 + 0.1*0.2171903
    cfg = RewardConfig(weights={"pos": 0.4, "ste": 0.3, "vel": 0.2, "tem": 0.1})
    weighted = 0.4 / 6 + 0.3 * 0.10280837917801415 + 0.2 * 0.11438191683587333 + 0.1 * 0.2171903
    assert score([respond(PRED)], cfg).terms["penalty"][0] == pytest.approx(weighted)


@pytest.mark.parametrize("term", list(TERMS))
def test_each_term_switches_off(term: str) -> None:
    full = score([respond(PRED)])
    off = score([respond(PRED)], RewardConfig(weights={term: 0.0}))
    removed = full.terms[term][0]
    assert off.terms["penalty"][0] == pytest.approx(full.terms["penalty"][0] - removed)
    assert off.terms[term][0] == pytest.approx(removed)  # still reported


def test_bicycle_steering() -> None:
    rb = score([respond(PRED)], RewardConfig(steering="bicycle"))
    # delta_k = atan(L * kappa_k), kappa_k = dtheta_k / ((ds_{k-1} + ds_k) / 2), the vertex
    # curvature where segment k starts. Segment 6 (1, 1) turns pi/4 from segment 5 (1, 0),
    # over (1 + sqrt(2)) / 2 of path: delta_6 = atan(2.588 * (pi/4) / 1.2071068) = 1.0348962.
    # (It was atan(2.588 * (pi/4) / sqrt(2)) = 0.9629202 when dtheta was divided by ds_6
    # alone, which also gave a constant-radius turn half its angle at step 1.) GT deltas 0.
    delta = math.atan(2.588 * (PI / 4) / ((1 + math.sqrt(2)) / 2))
    assert rb.terms["ste"][0] == pytest.approx(delta**2 / 6)
    # r_tem: (delta_6 - delta_5)^2 / 6 + the unchanged speed part (2 sqrt(2) - 2)^2 / 6
    assert rb.terms["tem"][0] == pytest.approx(delta**2 / 6 + (2 * math.sqrt(2) - 2) ** 2 / 6)


def test_stopped_segments_carry_the_heading_and_angles_wrap() -> None:
    # Prediction segment 2 is 0.01 m sideways and GT segment 2 has length 0; both
    # are < heading_eps = 0.05, so both carry heading 0 (not pi/2, and not atan2(0, 0)).
    stop = np.array([[1, 0], [1, 0.01], [2, 0.01], [3, 0.01], [4, 0.01], [5, 0.01]], float)
    gt = np.array([[1, 0], [1, 0], [2, 0], [3, 0], [4, 0], [5, 0]], float)
    rb = score_batch([respond(stop)], gt[None], np.array([2.0]), RewardConfig())
    assert rb.terms["ste"][0] == 0.0
    assert rb.terms["pos"][0] == pytest.approx(5 * 0.01**2 / 6)
    # GT heads at +179 deg, the prediction at -179 deg: the wrapped difference is 2 deg.
    a, b = math.radians(179), math.radians(-179)
    gt = np.array([[k * math.cos(a), k * math.sin(a)] for k in range(1, 7)])
    pred = np.array([[k * math.cos(b), k * math.sin(b)] for k in range(1, 7)])
    text = format_response("t", pred, 9)
    rb = score_batch([text], gt[None], np.array([2.0]), RewardConfig())
    assert rb.terms["ste"][0] == pytest.approx(math.radians(2) ** 2, rel=1e-6)


def test_initial_speed_acts_on_the_temporal_term_only() -> None:
    # v_0 = 5 instead of 2: (v_1 - v_0)^2 / 6 grows from 0 to 9 / 6.
    slow, fast = score([respond(GT)], v0=2.0), score([respond(GT)], v0=5.0)
    assert fast.terms["tem"][0] - slow.terms["tem"][0] == pytest.approx(9 / 6)
    assert fast.terms["pos"][0] == slow.terms["pos"][0] == 0.0


def test_invalid_answers_get_the_floor() -> None:
    texts = ["no answer", respond(PRED)[:-3], "<answer>(1, 2)</answer>"]
    rb = score(texts)
    assert not rb.valid.any()
    assert rb.reward.tolist() == rb.r_acc.tolist() == rb.format.tolist() == [0.0] * 3
    assert rb.terms["penalty"].tolist() == [0.0] * 3
    assert all(row["pos"] is None and row["total"] == 0.0 for row in rb.rows())
    neg = score(texts[:1] + [respond(GT + 500.0)], RewardConfig(transform="neg", neg_floor=-50))
    assert neg.r_acc.tolist() == [-50.0, -50.0]  # a wild valid answer is clamped to the floor


def test_format_counts_only_when_enabled_and_lenient_answers_score() -> None:
    lenient = f"<answer>{respond(PRED).split('<answer>')[1]} done"
    rb = score([lenient, respond(PRED)], RewardConfig(use_format=False))
    assert rb.format.tolist() == [0.0, 1.0]
    assert rb.reward.tolist() == rb.r_acc.tolist()
    assert rb.r_acc[0] == rb.r_acc[1]


def test_batch_rows_means_concat() -> None:
    rb = score([respond(GT), respond(PRED), "junk"])
    means = rb.means()
    assert means["valid_rate"] == pytest.approx(2 / 3)
    assert means["total"] == pytest.approx(rb.reward.mean())
    assert means["pos"] == pytest.approx((0 + 1 / 6) / 2)  # over valid rows only
    both = RewardBatch.concat([rb, rb.subset(np.array([2, 0]))])
    assert len(both) == 5 and both.valid.tolist() == [True, True, False, False, True]
    assert len(RewardBatch.concat([])) == 0 and RewardBatch.concat([]).means()["total"] == 0.0
    with pytest.raises(ValueError, match="RewardBatch.format"):
        dataclasses.replace(rb, format=np.zeros(2))


@pytest.mark.parametrize(
    "change",
    [
        {"transform": "log"},
        {"steering": "ackermann"},
        {"weights": {"pos": -1.0}},
        {"weights": {"tem": math.inf}},
        {"weights": {"jerk": 1.0}},
        {"heading_eps": 0.0},
        {"wheelbase": 0.0},
    ],
)
def test_bad_config_is_named(change: dict) -> None:
    key, value = next(iter(change.items()))
    name = f"{key}.{next(iter(value))}" if isinstance(value, dict) else key
    with pytest.raises(ValueError, match=f"reward.{name}"):
        check_reward_config(RewardConfig(**change))


def test_unknown_term_names_the_known_ones() -> None:
    with pytest.raises(ValueError, match=f"known: {', '.join(TERMS)}$"):
        check_reward_config(RewardConfig(weights={"jerk": 1.0}))


def test_bad_targets_are_an_error() -> None:
    with pytest.raises(ValueError, match="targets"):
        score_batch(["x"], np.full((1, 6, 2), np.nan), np.zeros(1), RewardConfig())
    with pytest.raises(ValueError, match="expected targets"):
        score_batch(["x", "y"], GT[None], np.zeros(2), RewardConfig())


# --------------------------------------------------------------------------- properties

coords = st.floats(-30, 30, allow_nan=False)
trajectories = st.lists(st.tuples(coords, coords), min_size=6, max_size=6).map(np.array)
configs = st.builds(
    RewardConfig,
    transform=st.sampled_from(["inv", "exp", "neg"]),
    steering=st.sampled_from(["heading", "bicycle"]),
    weights=st.fixed_dictionaries(
        {"pos": st.floats(0, 2), "ste": st.floats(0, 2), "vel": st.sampled_from([0.0, 1.0])}
    ),
    use_format=st.booleans(),
)


def _forward(rng_seed: int) -> np.ndarray:
    """A plausible GT: forward speed 1-15 m/s, gentle yaw (every segment > heading_eps)."""
    rng = np.random.default_rng(rng_seed)
    v, yaw = rng.uniform(1, 15, 6), np.cumsum(rng.normal(0, 0.1, 6))
    return np.cumsum(np.stack([v * np.cos(yaw), v * np.sin(yaw)], 1) * 0.5, 0)


@settings(max_examples=150, deadline=None)
@given(trajectories, trajectories, st.floats(0, 20), configs)
def test_vectorised_equals_the_oracle(pred, gt, v0, cfg) -> None:
    text = format_response("t", pred, 3)
    if cfg.steering == "bicycle":
        # A segment reversing its predecessor turns by exactly +-pi, where the sign of
        # the bicycle angle is a coin toss of the last bit of atan2: skip that tie.
        for traj in (parse_answer(text, strict=False), gt):
            turn = np.abs(heading_changes(traj[None], RewardConfig().heading_eps))
            assume(not np.any(np.abs(turn - PI) < 1e-9))
    row = score_batch([text], gt[None], np.array([v0]), cfg).rows()[0]
    oracle = score_one(text, gt, v0, cfg)
    assert row.keys() == oracle.keys()
    for k, v in oracle.items():
        assert row[k] == (pytest.approx(v, rel=1e-9, abs=1e-12) if isinstance(v, float) else v)


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**31), st.floats(0, 20))
def test_perfect_answer_has_zero_errors_and_the_best_reward(seed, v0) -> None:
    gt = np.round(_forward(seed), 2)
    no_tem = RewardConfig(weights={"tem": 0.0})
    for cfg in (RewardConfig(), no_tem, RewardConfig(transform="exp")):
        rb = score_batch([respond(gt)], gt[None], np.array([v0]), cfg)
        assert rb.terms["pos"][0] == rb.terms["ste"][0] == rb.terms["vel"][0] == 0.0
        # Only r_tem (smoothness of the prediction itself, no reference) remains.
        expected_p = rb.terms["tem"][0] if cfg is not no_tem else 0.0
        assert rb.terms["penalty"][0] == pytest.approx(expected_p)
    best = score_batch([respond(gt)], gt[None], np.array([v0]), no_tem)
    assert best.r_acc[0] == 1.0  # the transform's maximum


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**31), st.floats(-PI, PI))
def test_reward_falls_as_a_uniform_offset_grows(seed, angle) -> None:
    # r_tem is left out: it scores smoothness, not closeness, and an offset can
    # make a jerky GT's first segment smoother.
    gt = _forward(seed)
    offsets = np.linspace(0, 6, 13)
    direction = np.array([math.cos(angle), math.sin(angle)])
    texts = [respond(gt + s * direction) for s in offsets]
    n = len(texts)
    rb = score_batch(texts, np.stack([gt] * n), np.full(n, 5.0), RewardConfig(weights={"tem": 0.0}))
    assert (np.diff(rb.reward) <= 1e-12).all()
    assert rb.reward[-1] < rb.reward[0]


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=200), st.sampled_from(["inv", "exp", "neg"]))
def test_any_text_gets_a_finite_reward(text, transform) -> None:
    for t in (text, f"<answer>{text}</answer>", f"<think>{text}</think><answer>{text}</answer>"):
        rb = score([t], RewardConfig(transform=transform))
        for values in (rb.reward, rb.format, rb.r_acc, *rb.terms.values()):
            assert np.isfinite(values).all()


# --------------------------------------------------------------------------- loader


def _sample(i: int) -> Sample:
    state = EgoState(t=0.0, x=0.0, y=0.0, heading=0.0, speed=2.0, accel=(0.0, 0.0), steering=0.0)
    agents = tuple(() for _ in range(6))
    return Sample(f"s{i}", "images/s.png", (state,), GT.copy(), agents, None, {})


def test_builtin_reward_reads_targets_and_speed_from_samples() -> None:
    fn = load_reward_fn(RewardConfig())
    rb = fn([respond(PRED), "junk"], [_sample(0), _sample(1)])
    np.testing.assert_array_equal(rb.reward, score([respond(PRED), "junk"]).reward)
    with pytest.raises(ValueError, match="2 responses for 1 samples"):
        fn(["a", "b"], [_sample(0)])


def test_custom_reward_by_name(tmp_path, monkeypatch) -> None:
    (tmp_path / "my_rewards.py").write_text(
        "import numpy as np\n"
        "def length(responses, samples):\n"
        "    return np.array([len(r) / 100 for r in responses])\n"
        "def broken(responses, samples):\n"
        "    return np.full(len(responses), np.nan)\n"
        "NOT_CALLABLE = 3\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    fn = load_reward_fn(RewardConfig(custom="my_rewards:length"))
    rb = fn([respond(PRED), "junk"], [_sample(0), _sample(1)])
    assert rb.reward[1] == pytest.approx(0.04) and rb.r_acc[1] == rb.reward[1]
    assert rb.format.tolist() == [1.0, 0.0] and rb.valid.tolist() == [True, False]
    assert pickle.loads(pickle.dumps(fn))(["ab"], [_sample(0)]).reward[0] == 0.02
    with pytest.raises(ValueError, match="my_rewards:broken.*non-finite"):
        load_reward_fn(RewardConfig(custom="my_rewards:broken"))(["a"], [_sample(0)])


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("no_colon", "expected 'module:function'"),
        ("no_such_module_r2:f", "cannot import 'no_such_module_r2'"),
        ("json:no_such_fn", "has no attribute 'no_such_fn'"),
        ("math:pi", "not callable"),
    ],
)
def test_bad_custom_reward_names_the_spec(spec: str, message: str) -> None:
    with pytest.raises(ValueError, match=f"reward.custom='{spec}'.*{message}"):
        load_reward_fn(RewardConfig(custom=spec))
