"""Sleep level 2 made honest on the CPU: with ``rollout.sleep_when_idle`` the HF engine
discards its weights when it sleeps, as vLLM does, and refuses to generate until a
sync. A GRPO run sleeps the engine for every learner phase and never generates on
discarded weights: not in the evaluation's chunks, not in the step after one."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch
from ray_fixtures import build_world, tiny_config

from r2dist.data.io import load_dataset
from r2dist.rollout.base import SamplingParams
from r2dist.runtime.local import LocalRuntime
from r2dist.tracking.tracker import Tracker
from r2dist.train.checkpoint import RunProgress
from r2dist.train.context import RunContext
from r2dist.train.grpo import run_grpo
from r2dist.workers.rollout_worker import RolloutWorker

IDS = ["s0", "s1"]
PARAMS = SamplingParams(max_new_tokens=6, greedy=True)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("sleep")
    splits, model = build_world(root, n=4)
    return root, splits, model


def config(root, sleep: bool, **sections):
    return dataclasses.replace(tiny_config(root, rollout={"sleep_when_idle": sleep}, **sections), runtime="local")


def test_a_sleeping_engine_has_no_weights_until_the_next_sync(world):
    root, splits, model = world
    worker = RolloutWorker(config(root, True), model, splits)
    weights = {k: v.clone() for k, v in worker.engine.model.state_dict().items()}
    before = worker.generate("train", IDS, 2, PARAMS)
    worker.sleep()
    assert all(torch.isnan(p).all() for p in worker.engine.model.parameters())
    with pytest.raises(RuntimeError, match="sleeping engine"):
        worker.generate("train", IDS, 2, PARAMS)
    worker.load_weights(weights, version=1)
    after = worker.generate("train", IDS, 2, PARAMS)
    assert [[g.token_ids for g in group] for group in after] == [[g.token_ids for g in group] for group in before]


def test_without_sleep_when_idle_sleep_keeps_the_weights(world):
    root, splits, model = world
    worker = RolloutWorker(config(root, False), model, splits)
    worker.sleep()
    assert not any(torch.isnan(p).any() for p in worker.engine.model.parameters())
    worker.generate("train", IDS, 1, PARAMS)


class Watched(LocalRuntime):
    """The local runtime, recording whether the rollout engine is asleep whenever the
    learner computes (its log-probs and its updates)."""

    def __init__(self, cfg, splits):
        super().__init__(cfg, splits)
        self.engines, self.asleep_in_learner = [], []

    def rollout(self, model_path):
        worker = super().rollout(model_path)
        self.engines.append(worker.engine)
        return worker

    def learner(self, *args, **kwargs):
        learner = super().learner(*args, **kwargs)
        for name in ("logprobs", "grpo_update"):
            method = getattr(learner, name)

            def watched(*a, _method=method, **k):
                self.asleep_in_learner.append(self.engines[-1].asleep)
                return _method(*a, **k)

            setattr(learner, name, watched)
        return learner


def grpo_with_evaluations(root, splits, model, sleep: bool) -> tuple[Watched, list[dict]]:
    """Three GRPO steps, evaluated after the first two in chunks of one sample."""
    cfg = config(
        root / ("sleep" if sleep else "awake"), sleep,
        grpo={"steps": 3, "prompts_per_step": 2, "micro_batch_size": 2, "lr": 1e-3},
        eval={"every_n_steps": 1, "batch_size": 1, "max_new_tokens": 12, "num_plots": 0},
        checkpoint={"every_n_steps": 100},
    )  # fmt: skip
    runtime = Watched(cfg, splits)
    data = load_dataset(splits["train"])
    out = root / ("sleep" if sleep else "awake") / "run"
    with Tracker(cfg.logging, out) as tracker:
        ctx = RunContext(cfg, out, runtime, tracker, RunProgress(out), data, data, {"grpo": 0})
        run_grpo(ctx, model, model, None, 0)
    records = [r for r in tracker_records(out) if any(k.startswith("eval/") for k in r)]
    return runtime, records


def tracker_records(out) -> list[dict]:
    import json

    return [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]


def test_grpo_sleeps_for_the_learner_and_evaluates_on_synced_weights(world):
    root, splits, model = world
    slept, slept_evals = grpo_with_evaluations(root, splits, model, sleep=True)
    awake, awake_evals = grpo_with_evaluations(root, splits, model, sleep=False)
    assert slept.asleep_in_learner and all(slept.asleep_in_learner)  # every learner call
    assert not any(awake.asleep_in_learner)
    assert len(slept_evals) == 2  # after steps 1 and 2; the last step's is the pipeline's
    for a, b in zip(slept_evals, awake_evals, strict=True):
        keys = [k for k in a if k.startswith("eval/") and isinstance(a[k], float) and math.isfinite(a[k])]
        assert keys and {k: a[k] for k in keys} == {k: b[k] for k in keys}
