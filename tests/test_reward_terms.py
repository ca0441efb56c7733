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
from r2dist.evaluation import evaluate
from r2dist.rewards import load_reward_fn
from r2dist.rewards.terms import TERMS, Kinematics, term
from r2dist.rollout.base import Generation
from r2dist.tracking import keys
from r2dist.tracking.tracker import Tracker
from r2dist.train.grpo import log_samples_table, step_metrics
from r2dist.train.timing import PhaseTimer
from r2dist.workers.learner_stats import GRPOStats

GT = np.array([[2.0 * k, 0.0] for k in range(1, 7)])
PRED = GT + np.array([[0.0, 0.5 * k] for k in range(1, 7)])  # drifts 0.5 m/step to the left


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
    four = sum(scores.terms[k][0] for k in ("pos", "ste", "vel", "tem"))
    assert scores.terms["penalty"][0] == pytest.approx(four + 0.5 * 9.0)
    off = load_reward_fn(RewardConfig(weights={"lat": 0.0}))(responses, samples)
    assert off.terms["penalty"][0] == pytest.approx(four)  # the weight turns it off

    metrics, table = _logged(scores, tmp_path)
    assert metrics[keys.reward_mean("lat")] == 9.0  # over the valid row
    assert table[0]["lat"] == 9.0 and table[1]["lat"] is None
    assert {"total", "format", "r_acc", "pos", "penalty"} <= set(table[0])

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
    assert keys.reward_mean("pos") not in metrics  # no physics term is invented
    assert [row["chars"] for row in table] == [100.0, 300.0]


def test_a_term_name_that_clashes_with_a_score_is_refused() -> None:
    from r2dist.rewards import RewardBatch

    one = np.ones(1)
    with pytest.raises(ValueError, match="'total' is not a term name"):
        RewardBatch(one, one, one, np.ones(1, dtype=bool), {"total": one})
    with pytest.raises(ValueError, match="expected a new identifier"):
        term("pos", 1.0)(lambda k: k.v)


def test_a_floor_chunk_joins_scored_chunks_and_keeps_their_terms() -> None:
    from r2dist.rewards import RewardBatch
    from r2dist.runtime.reward_pool import floor_batch

    scored = load_reward_fn(RewardConfig())([format_response("x", PRED, 2)], [_sample(0)])
    both = RewardBatch.concat([scored, floor_batch(2, RewardConfig())])
    assert list(both.terms) == ["pos", "ste", "vel", "tem", "penalty"]
    assert both.valid.tolist() == [True, False, False]
    assert both.means()["pos"] == scored.terms["pos"][0]  # floor rows are invalid: not counted
    custom = RewardBatch.from_totals(np.ones(1), np.ones(1), np.ones(1, dtype=bool))
    with pytest.raises(ValueError, match="a batch with valid rows lacks"):
        RewardBatch.concat([scored, custom])
