"""The asynchronous actor-learner (algorithm.max_staleness): k = 0 is the synchronous
step bit for bit, k = 1 samples each batch one version behind and corrects for it,
and runtime=local and runtime=ray train on the same batches to the same weights."""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import pytest
import ray
import torch
from ray_fixtures import build_world, start_local_ray, tiny_config

from r2dist.algo import group_advantages, grpo_loss
from r2dist.config import AlgorithmConfig
from r2dist.data.io import load_dataset
from r2dist.recipes import RecipeError, load_config
from r2dist.rollout.base import Generation, SamplingParams
from r2dist.runtime.local import LocalRuntime
from r2dist.runtime.ray_runtime import RayRuntime
from r2dist.tracking import keys
from r2dist.train.data_order import step_ids
from r2dist.train.grpo import async_metrics, grpo_step
from r2dist.train.rollout_queue import RolloutQueue, load_inflight, sampling_params
from r2dist.train.timing import PhaseTimer
from r2dist.workers.learner import GRPOBatch
from r2dist.workers.rollout_worker import Ready, Rollouts

STEPS = 3


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("async")
    splits, model = build_world(root, n=6)
    return SimpleNamespace(root=root, splits=splits, model=model, train=load_dataset(splits["train"]))


def config(world, k: int, runtime: str = "local"):
    cfg = tiny_config(
        world.root,
        learner={"backend": "torch"},
        reward={"custom": "length_reward:length_mod_seven"},
        rollout={"group_size": 4, "max_new_tokens": 8},
        algorithm={"max_staleness": k},
    )
    return dataclasses.replace(cfg, runtime=runtime)


def workers(runtime, world):
    return runtime.rollout(world.model), runtime.reward(), runtime.learner("grpo", world.model, world.model)


def train(cfg, world, runtime, steps: int = STEPS) -> dict:
    """``steps`` GRPO steps through the run's queue; the metrics and the final weights."""
    ws = workers(runtime, world)
    ctx = SimpleNamespace(cfg=cfg, train=world.train)
    queue = RolloutQueue(cfg, world.train, ws[0], 0, steps)
    metrics = [grpo_step(ctx, ws, step, queue)[0] for step in range(steps)]
    return {"metrics": metrics, "weights": ws[2].full_state_dict()}


def synchronous_by_hand(cfg, world, steps: int = STEPS) -> dict[str, torch.Tensor]:
    """The synchronous GRPO step written out with the workers' own calls."""
    rollout, reward, learner = workers(LocalRuntime(cfg, world.splits), world)
    G = cfg.rollout.group_size
    for step in range(steps):
        ids = step_ids([s.id for s in world.train.samples], cfg.grpo.prompts_per_step, cfg.seed, "grpo", step)
        responses = [g for group in rollout.generate("train", ids, G, sampling_params(cfg, step)) for g in group]
        row_ids = [i for i in ids for _ in range(G)]
        scores = reward.score("train", row_ids, [r.text for r in responses])
        advantages = group_advantages(torch.as_tensor(scores.reward, dtype=torch.float32), G, "sample")
        batch = GRPOBatch("train", row_ids, [r.token_ids for r in responses])
        learner.grpo_update(batch, None, learner.logprobs(batch, reference=True), advantages)
        rollout.load_weights(learner.sync_source(), version=step + 1)
    return learner.full_state_dict()


def assert_same_weights(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for name in a:
        assert torch.equal(a[name], b[name]), name


@pytest.fixture(scope="module")
def local_k1(world):
    cfg = config(world, 1)
    return train(cfg, world, LocalRuntime(cfg, world.splits))


def test_k0_is_the_synchronous_step_bit_for_bit(world):
    cfg = config(world, 0)
    run = train(cfg, world, LocalRuntime(cfg, world.splits))
    by_hand = synchronous_by_hand(cfg, world)
    assert_same_weights(run["weights"], by_hand)
    assert any(m["actor/grad_norm"] > 0 for m in run["metrics"])  # the steps did train
    assert all(m["async/staleness_max"] == 0 for m in run["metrics"])
    assert all("actor/behaviour_weight" not in m for m in run["metrics"])


def test_k1_trains_each_batch_one_version_behind_and_weights_it(world, local_k1):
    staleness = [m["async/staleness_max"] for m in local_k1["metrics"]]
    assert staleness == [0.0, 1.0, 1.0]
    weights = [m["actor/behaviour_weight"] for m in local_k1["metrics"]]
    # Step 0's batch was sampled by the weights that train on it, and the behaviour
    # log-probs are the learner's quantity (whole vocabulary, no suppressed tokens:
    # docs/method.md §3, "Stale batches"), so its weight is 1 up to float rounding.
    assert all(0.9 < w < 1.1 for w in weights)
    assert weights[0] == pytest.approx(1.0, abs=1e-5)
    assert all(m["async/dropped_batches"] == 0 for m in local_k1["metrics"])
    # k = 1 trained on other batches than k = 0, so its weights differ.
    cfg0 = config(world, 0)
    sync = train(cfg0, world, LocalRuntime(cfg0, world.splits))
    assert any(not torch.equal(sync["weights"][n], w) for n, w in local_k1["weights"].items())


def test_a_batch_staler_than_k_is_dropped_counted_and_sampled_again(world):
    cfg = config(world, 0)
    ws = workers(LocalRuntime(cfg, world.splits), world)
    queue = RolloutQueue(cfg, world.train, ws[0], 0, 2)
    queue.fill(0)
    queue.take(0)
    queue.fill(1)
    fresh = queue._resolve(1, queue.pending[1])
    # One response sampled two versions back makes the whole batch too stale.
    queue.pending[1] = dataclasses.replace(fresh, versions=[-1, *fresh.versions[1:]])
    batch = queue.take(1)
    assert (queue.dropped, batch.version) == (1, 0)


def test_each_response_keeps_its_version_and_staleness_is_their_mean_and_max(world):
    """A revived worker's share, sampled at version 5 beside three of the built weights
    (engine version 0, i.e. the queue's first step 3): the step-6 mean and max differ."""
    groups = [[Generation([1], "a", True, version=v) for v in (0, 0, 0, 5)]]
    rollout = SimpleNamespace(submit=lambda *args: Ready(Rollouts(groups, generate_s=1.5)))
    queue = RolloutQueue(config(world, 3), world.train, rollout, 3, 7)
    queue.fill(6)
    batch = queue.take(6)
    assert (batch.versions, batch.version) == ([3, 3, 3, 5], 3)
    timer = PhaseTimer()
    timer.seconds = {"step": 2.0, "ref": 0.25, "update": 0.75}
    metrics = async_metrics(6, batch, timer, dropped=0)
    assert (metrics[keys.ASYNC_STALENESS_MEAN], metrics[keys.ASYNC_STALENESS_MAX]) == (2.5, 3.0)
    assert metrics[keys.timing("rollout_waits_for_learner")] == 0.5  # the step beyond generation
    assert metrics[keys.ASYNC_LEARNER_IDLE] == 0.5


def test_the_decoupled_objective_by_hand():
    """One row, two tokens: logp = prox (one update per batch), behaviour one version older."""
    cfg = AlgorithmConfig(kl_coef=0.0, behaviour_weight_cap=0.0)
    logp = torch.tensor([[-1.0, -2.0]], requires_grad=True)
    prox = logp.detach().clone()
    behaviour = torch.tensor([[-1.5, -1.0]])
    mask = torch.tensor([[True, True]])
    adv = torch.tensor([2.0])
    loss, stats = grpo_loss(logp, prox, None, adv, mask, cfg, behaviour_logp=behaviour)
    # w = exp(prox - behaviour) = (e^0.5, e^-1); ratio 1, so the token terms are -w * A.
    w = torch.tensor([math.exp(0.5), math.exp(-1.0)])
    assert float(loss.detach()) == pytest.approx(float(-(w * 2.0).mean()), rel=1e-6)
    assert float(stats["behaviour_weight"]) == pytest.approx(float(w.mean()), rel=1e-6)
    loss.backward()
    # d/dlogp of -w * A * exp(logp - prox), at logp = prox: -w * A / 2 tokens.
    torch.testing.assert_close(logp.grad, (-w * 2.0 / 2).unsqueeze(0))
    capped, _ = grpo_loss(
        logp, prox, None, adv, mask, dataclasses.replace(cfg, behaviour_weight_cap=1.2), behaviour_logp=behaviour
    )
    assert float(capped) == pytest.approx(-(1.2 + math.exp(-1.0)) * 2.0 / 2, rel=1e-6)
    # With no behaviour given, the same call is today's objective: -A.
    plain, _ = grpo_loss(logp, prox, None, adv, mask, cfg)
    assert float(plain) == pytest.approx(-2.0)


def test_in_flight_batches_survive_a_checkpoint(world, tmp_path):
    cfg = config(world, 1)
    ws = workers(LocalRuntime(cfg, world.splits), world)
    queue = RolloutQueue(cfg, world.train, ws[0], 0, 4)
    queue.fill(0)
    queue.take(0)
    queue.save(tmp_path)
    restored = load_inflight(tmp_path)
    assert [b.step for b in restored] == [1]
    assert restored[0] == queue._resolve(1, queue.pending[1])
    resumed = RolloutQueue(cfg, world.train, ws[0], 1, 4, restored)
    resumed.fill(1)
    assert sorted(resumed.pending) == [1, 2] and resumed.take(1) == restored[0]
    (tmp_path / "inflight.json").write_text("{not json")
    with pytest.raises(ValueError, match="inflight.json"):
        load_inflight(tmp_path)


def test_a_colocated_layout_refuses_staleness_and_names_the_split_recipe():
    with pytest.raises(RecipeError, match="grpo_7b_async"):
        load_config("grpo_7b", ["algorithm.max_staleness=1"])
    cfg = load_config("grpo_7b_async", [])
    assert (cfg.algorithm.max_staleness, cfg.ray.colocate) == (1, False)
    assert load_config("local", ["algorithm.max_staleness=1", "runtime=ray"]).algorithm.max_staleness == 1


@pytest.fixture(scope="module")
def cluster():
    start_local_ray(num_cpus=4)
    yield
    ray.shutdown()


def test_ray_trains_on_the_batches_local_does(cluster, world, local_k1):
    cfg = config(world, 1, runtime="ray")
    runtime = RayRuntime(cfg, world.splits)
    try:
        run = train(cfg, world, runtime)
    finally:
        runtime.shutdown()
    for got, expected in zip(run["metrics"], local_k1["metrics"], strict=True):
        for key in ("async/staleness_max", "actor/behaviour_weight", "actor/grad_norm", "reward/total/mean"):
            assert got[key] == pytest.approx(expected[key], rel=1e-5, abs=1e-7), key
    for name, w in local_k1["weights"].items():
        torch.testing.assert_close(run["weights"][name], w, rtol=1e-5, atol=1e-6)


def test_an_engine_asleep_in_the_learner_phase_cannot_sample_ahead():
    with pytest.raises(RecipeError, match=r"rollout\.sleep_when_idle.*next batch"):
        load_config("grpo_7b_async", ["rollout.sleep_when_idle=true"])


def test_the_learner_phase_does_not_wait_for_the_batch_in_flight(cluster, world):
    """Engines that never sleep get no sleep call: queued behind the next batch's
    generation on the rollout actor, it held the learner until that batch was done, so
    ``max_staleness=1`` overlapped nothing (tools/bench_async.py measured 1.02x)."""
    cfg = config(world, 1, runtime="ray")
    runtime = RayRuntime(cfg, world.splits)
    try:
        rollout = runtime.rollout(world.model)
        pending = rollout.submit("train", [s.id for s in world.train.samples], 8, SamplingParams(max_new_tokens=64))
        rollout.sleep()  # the learner phase begins
        done, _ = ray.wait(pending.refs, num_returns=len(pending.refs), timeout=0)
        assert not done  # still generating: sleep returned without waiting for it
        assert len(pending.result().groups) == len(world.train.samples)
    finally:
        runtime.shutdown()
