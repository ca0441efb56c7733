"""Reward terms are data: a new term, or a custom reward's own terms, reach every log."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from r2dist.config import Config, LoggingConfig, RewardConfig, RolloutConfig
from r2dist.data.prompts import format_response
from r2dist.data.schema import EgoState, Sample
from r2dist.driving.kinematics import WAYPOINT_DT
from r2dist.evaluation import evaluate
from r2dist.rewards import load_reward_fn
from r2dist.rewards.physics import accuracy_terms, penalty
from r2dist.rewards.terms import PENALTY, TERMS, Kinematics, term
from r2dist.rollout.base import Generation
from r2dist.tracking import keys
from r2dist.tracking.tracker import Tracker
from r2dist.train.grpo import log_samples_table, step_metrics
from r2dist.train.timing import PhaseTimer
from r2dist.workers.learner_stats import GRPOStats

GT = np.array([[2.0 * k, 0.0] for k in range(1, 7)])
PRED = GT + np.array([[0.0, 0.5 * k] for k in range(1, 7)])  # drifts 0.5 m/step to the left
BUILT_IN = tuple(TERMS)  # the registry's terms, before a test registers one of its own


def _sample(i: int) -> Sample:
    state = EgoState(0.0, 0.0, 0.0, 0.0, 4.0, (0.0, 0.0), 0.0)
    return Sample(f"s{i}", "images/s.png", (state,), GT.copy(), tuple(() for _ in range(6)), None)


@pytest.fixture
def lateral_term():
    """Register a fifth term, ``lat`` (final lateral error^2, default weight 0.5), for one test."""
    before = dict(TERMS)

    @term("lat", 0.5)
    def final_lateral(k: Kinematics) -> np.ndarray:
        return (k.pred[:, -1, 1] - k.gt[:, -1, 1]) ** 2

    yield
    TERMS.clear()
    TERMS.update(before)


def _logged(scores, tmp_path) -> tuple[dict[str, float], list[dict]]:
    """What a GRPO step logs of ``scores``: its metrics and its samples table."""
    n = len(scores)
    responses = [Generation([1, 2, 3], "text", True) for _ in range(n)]
    timer = PhaseTimer()
    with timer("step"):
        pass
    rewards = torch.as_tensor(scores.reward, dtype=torch.float32)
    cfg = Config(rollout=RolloutConfig(group_size=n))
    metrics = step_metrics(cfg, GRPOStats(lr=1e-6), scores, rewards, responses, timer, 0)
    tracker = Tracker(LoggingConfig(wandb=False), tmp_path)
    scored = list(zip([f"s{i}" for i in range(n)], responses, scores.rows(), strict=True))
    log_samples_table(SimpleNamespace(tracker=tracker), scored, step=1)
    tracker.finish()
    table = (tmp_path / "tables").glob("*.jsonl")
    return metrics, [json.loads(line) for line in next(table).read_text().splitlines()]


def test_a_fifth_term_is_one_function_and_one_default(lateral_term, tmp_path) -> None:
    responses = [format_response("drift", PRED, 2), "junk"]
    samples = [_sample(0), _sample(1)]
    scores = load_reward_fn(RewardConfig())(responses, samples)
    assert scores.terms["lat"].tolist() == [9.0, 0.0]  # (3 m)^2; 0 where invalid
    built_in = sum(TERMS[k].weight * scores.terms[k][0] for k in BUILT_IN)
    assert scores.terms[PENALTY][0] == pytest.approx(built_in + 0.5 * 9.0)
    off = load_reward_fn(RewardConfig(weights={"lat": 0.0}))(responses, samples)
    assert off.terms[PENALTY][0] == pytest.approx(built_in)  # the weight turns it off

    metrics, table = _logged(scores, tmp_path)
    assert metrics[keys.reward_mean("lat")] == 9.0  # over the valid row
    assert table[0]["lat"] == 9.0 and table[1]["lat"] is None
    assert {"total", "format", "r_acc", *BUILT_IN, PENALTY} <= set(table[0])

    result = evaluate(samples, responses, RewardConfig())
    assert result.metrics["reward"]["lat"] == 9.0
    assert [row["lat"] for row in result.per_sample] == [9.0, None]


def test_a_custom_reward_logs_its_own_terms(tmp_path, monkeypatch) -> None:
    (tmp_path / "my_terms.py").write_text(
        "import numpy as np\n"
        "from r2dist.rewards import RewardBatch\n"
        "def brevity(responses, samples):\n"
        "    n = np.array([len(r) for r in responses], dtype=float)\n"
        "    short = 1.0 / (1.0 + n / 100)\n"
        "    ok = np.ones(len(responses), dtype=bool)\n"
        "    return RewardBatch(short, np.zeros(len(n)), short, ok, {'chars': n, 'short': short})\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    fn = load_reward_fn(RewardConfig(custom="my_terms:brevity"))
    scores = fn(["a" * 100, "b" * 300], [_sample(0), _sample(1)])
    metrics, table = _logged(scores, tmp_path / "run")
    assert metrics[keys.reward_mean("chars")] == 200.0
    assert metrics[keys.reward_mean("short")] == pytest.approx((0.5 + 0.25) / 2)
    assert metrics[keys.reward_mean("total")] == pytest.approx((0.5 + 0.25) / 2)
    assert not any(keys.reward_mean(t) in metrics for t in TERMS)  # no physics term is invented
    assert [row["chars"] for row in table] == [100.0, 300.0]


def test_a_term_name_that_clashes_with_a_score_is_refused() -> None:
    from r2dist.rewards import RewardBatch

    one = np.ones(1)
    with pytest.raises(ValueError, match="'total' is not a term name"):
        RewardBatch(one, one, one, np.ones(1, dtype=bool), {"total": one})
    with pytest.raises(ValueError, match="expected a new identifier"):
        term(BUILT_IN[0], 1.0)(lambda k: k.v)


def test_a_floor_chunk_joins_scored_chunks_and_keeps_their_terms() -> None:
    from r2dist.rewards import RewardBatch
    from r2dist.runtime.reward_pool import floor_batch

    scored = load_reward_fn(RewardConfig())([format_response("x", PRED, 2)], [_sample(0)])
    both = RewardBatch.concat([scored, floor_batch(2, RewardConfig())])
    assert list(both.terms) == [*TERMS, PENALTY]
    assert both.valid.tolist() == [True, False, False]
    first = BUILT_IN[0]
    assert both.means()[first] == scored.terms[first][0]  # floor rows are invalid: not counted
    custom = RewardBatch.from_totals(np.ones(1), np.ones(1), np.ones(1, dtype=bool))
    with pytest.raises(ValueError, match="a batch with valid rows lacks"):
        RewardBatch.concat([scored, custom])


@pytest.fixture
def comfort_term():
    """Register ``comfort`` (acceleration error^2 plus the predicted jerk^2), written against
    ``Kinematics`` alone, for one test."""
    before = dict(TERMS)

    @term("comfort", 1.0)
    def comfort(k: Kinematics) -> np.ndarray:
        jerk = np.diff(k.accel, axis=1) / k.dt
        return ((k.accel - k.accel_gt) ** 2).mean(axis=1) + (jerk**2).mean(axis=1)

    yield
    TERMS.clear()
    TERMS.update(before)


def test_a_comfort_term_needs_only_kinematics(comfort_term) -> None:
    """Kinematics carries the time step and the accelerations: a term written against it
    alone scores a car accelerating evenly at 2 m/s^2 from rest against one that stays."""
    t = WAYPOINT_DT * np.arange(1, 7)
    pred = np.stack([0.5 * 2.0 * t**2, np.zeros(6)], axis=-1)[None]
    gt = np.zeros_like(pred)
    terms = accuracy_terms(pred, gt, np.zeros(1), RewardConfig())
    assert terms["comfort"] == pytest.approx([4.0])  # (2 - 0)^2 everywhere, no jerk
    assert set(terms) == set(TERMS)  # it is scored with the registry's other terms
    built_in = sum(TERMS[k].weight * terms[k] for k in BUILT_IN)
    half = penalty(terms, RewardConfig(weights={"comfort": 0.5}))
    assert half == pytest.approx(built_in + 0.5 * 4.0)  # reward.weights.comfort, as any term
