"""runtime=ray on a real local Ray cluster: ZeRO-3 ranks, weight sync, reward pool, faults.

One cluster for the module. The 2-rank runtime is shared by the tests in
file order and torn down by the last one (a killed learner rank).
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import pytest
import ray
import torch
from ray_fixtures import build_world, start_local_ray, tiny_config

from r2dist.data.io import load_dataset
from r2dist.rewards.loader import PhysicsReward
from r2dist.rollout.base import SamplingParams
from r2dist.runtime.actors import StaleWeightsError
from r2dist.runtime.learner_group import LearnerGroupError
from r2dist.runtime.ray_runtime import RayRuntime
from r2dist.tracking.keys import REWARD_FAILED_CHUNKS as FAILED_CHUNKS
from r2dist.workers.learner import GRPOBatch

IDS = ["s0", "s1", "s2", "s3", "s4"]


@pytest.fixture(scope="module")
def cluster():
    start_local_ray(num_cpus=8)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("ray")
    splits, model = build_world(root)
    return SimpleNamespace(root=root, splits=splits, model=model)


def _config(world, ranks: int, workers: int = 1, rewards: int = 1):
    return tiny_config(
        world.root,
        learner={"num_ranks": ranks},
        rollout={"num_workers": workers},
        reward={"num_workers": rewards, "custom": "ray_rewards:flaky", "timeout_s": 3.0},
    )


def _batch(ids: list[str], seed: int) -> GRPOBatch:
    g = torch.Generator().manual_seed(seed)
    lengths = torch.randint(1, 6, (len(ids),), generator=g).tolist()
    return GRPOBatch(
        "train", ids, [torch.randint(100, 200, (n,), generator=g).tolist() for n in lengths]
    )


def _train(learner) -> dict:
    """An SFT step, a GRPO step on 5 rows, then one on a single row (idle ranks)."""
    out = {"sft": learner.sft_step("train", IDS[:4])}
    for name, ids, adv in (("grpo", IDS, [1.0, -1.0, 0.5, -0.5, 0.2]), ("one_row", ["s5"], [1.0])):
        batch = _batch(ids, seed=len(ids))
        old, ref = learner.logprobs(batch), learner.logprobs(batch, reference=True)
        out[name] = learner.grpo_update(batch, old, ref, torch.tensor(adv))
        out[name + "_logp"] = [t.clone() for t in old]
    out["weights"] = learner.full_state_dict()
    return out


@pytest.fixture(scope="module")
def one_rank(cluster, world):
    runtime = RayRuntime(_config(world, ranks=1), world.splits)
    try:
        return _train(runtime.learner("grpo", world.model, world.model))
    finally:
        runtime.shutdown()


@pytest.fixture(scope="module")
def two_ranks(cluster, world):
    runtime = RayRuntime(_config(world, ranks=2, workers=2, rewards=2), world.splits)
    learner = runtime.learner("grpo", world.model, world.model)
    yield SimpleNamespace(runtime=runtime, learner=learner, trained=_train(learner))
    runtime.shutdown()


def test_two_zero3_ranks_train_like_one(one_rank, two_ranks):
    two = two_ranks.trained
    for step in ("sft", "grpo", "one_row"):  # one_row: rank 1 has no rows and runs a dummy forward
        for key in ("loss", "grad_norm", "kl", "pg_loss", "entropy"):
            expected = getattr(one_rank[step], key, None)  # SFT has no kl, pg_loss, entropy
            if expected is not None:
                got = getattr(two[step], key)
                assert got == pytest.approx(expected, rel=1e-5, abs=1e-7), (step, key)
    for a, b in zip(one_rank["grpo_logp"], two["grpo_logp"], strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    assert one_rank["weights"].keys() == two["weights"].keys()
    for key, value in one_rank["weights"].items():
        torch.testing.assert_close(two["weights"][key], value, rtol=1e-5, atol=1e-6)


def test_sync_gives_every_rollout_worker_the_learner_weights_exactly(world, two_ranks):
    rollout = two_ranks.runtime.rollout(world.model)
    before = rollout.engine_weights(0)
    assert rollout.load_weights(two_ranks.learner.sync_source(), version=1) == 1
    learner = two_ranks.learner.full_state_dict()
    assert any(not torch.equal(before[k], v) for k, v in learner.items())  # the update moved them
    for worker in (0, 1):
        got = rollout.engine_weights(worker)
        assert got.keys() == learner.keys()
        assert all(torch.equal(got[k], v) for k, v in learner.items())
    groups = rollout.generate("train", IDS, 2, SamplingParams(max_new_tokens=4, seed=3))
    assert len(groups) == len(IDS) and all(len(g) == 2 for g in groups)
    with pytest.raises(StaleWeightsError, match="expects version 0"):
        ray.get(rollout.actors[0].sample.remote("train", IDS[:1], 1, SamplingParams(), 0))


def test_a_killed_rollout_worker_is_restarted_and_resynced(two_ranks):
    rollout = two_ranks.runtime._rollout
    params = SamplingParams(max_new_tokens=4, seed=3)
    expected = rollout.generate("train", IDS, 2, params)
    ray.kill(rollout.actors[1], no_restart=False)
    assert rollout.generate("train", IDS, 2, params) == expected
    assert ray.get(rollout.actors[1].ping.remote()) == 1
    learner = two_ranks.learner.full_state_dict()
    got = rollout.engine_weights(1)
    assert all(torch.equal(got[k], v) for k, v in learner.items())


def _answers(world, ids: list[str]) -> list[str]:
    from r2dist.data.prompts import sft_response

    by_id = load_dataset(world.splits["train"]).by_id()
    return [sft_response(by_id[i], "brief", 1) for i in ids]


def test_reward_pool_gives_failed_chunks_the_floor_and_counts_them(world, two_ranks):
    pool = two_ranks.runtime.reward()
    ids = IDS[:4]
    good = _answers(world, ids)
    truth = PhysicsReward(dataclasses.replace(pool.cfg.reward, custom="")).__call__(
        good, [load_dataset(world.splits["train"]).by_id()[i] for i in ids]
    )
    raised = pool.score("train", ids, good[:2] + ["RAISE", "x"])  # chunk 1 = rows 2-3
    assert raised.reward.tolist() == truth.reward[:2].tolist() + [0.0, 0.0]
    assert raised.format.tolist()[2:] == [0.0, 0.0] and not raised.valid[2:].any()
    assert pool.metrics() == {FAILED_CHUNKS: 1.0}
    slept = pool.score("train", ids, ["SLEEP", "x"] + good[2:])  # chunk 0 times out
    assert slept.reward.tolist() == [0.0, 0.0] + truth.reward[2:].tolist()
    assert pool.metrics() == {FAILED_CHUNKS: 2.0}
    again = pool.score("train", ids, good)  # the stuck actor was restarted
    assert again.reward.tolist() == truth.reward.tolist() and truth.valid.all()
    assert pool.metrics() == {FAILED_CHUNKS: 2.0}


def test_a_killed_reward_actor_is_restarted_and_the_grpo_step_completes(world, two_ranks):
    from r2dist.train.context import RunContext
    from r2dist.train.grpo import grpo_step

    rt = two_ranks.runtime
    train = load_dataset(world.splits["train"])
    ctx = RunContext(rt.cfg, world.root, rt, None, None, train, train, {"grpo": 0})
    workers = (rt._rollout, rt.reward(), two_ranks.learner)
    ray.kill(workers[1].actors[0], no_restart=False)
    metrics, scored = grpo_step(ctx, workers, step=1)
    assert len(scored) == rt.cfg.grpo.prompts_per_step * rt.cfg.rollout.group_size
    assert metrics[FAILED_CHUNKS] == 2.0  # unchanged: the dead actor's chunk was sent again
    assert ray.get(workers[0].actors[0].ping.remote()) == 2  # synced to the step's version


def test_a_dead_learner_rank_stops_the_run_with_a_clear_error(two_ranks):
    learner = two_ranks.learner
    ray.kill(learner.ranks[1])
    with pytest.raises(
        LearnerGroupError, match=r"learner rank 1 died \(ActorDiedError.*resume=auto"
    ):
        learner.sft_step("train", IDS[:4])
    assert learner.ranks == []  # the surviving rank was stopped too


@pytest.mark.slow
def test_checkpoints_resume_across_runtimes(cluster, world, tmp_path, caplog):
    """local -> ray (same layout: optimizer state too; 2 ranks: weights only) -> local."""
    from r2dist.runtime.local import LocalRuntime
    from r2dist.train.checkpoint import TrainerState, mark_complete

    cfg = _config(world, ranks=1)
    local_cfg = dataclasses.replace(cfg, runtime="local")
    local = LocalRuntime(local_cfg, world.splits).learner("sft", world.model)
    local.sft_step("train", IDS[:4])
    ckpt = tmp_path / "local"
    local.save(ckpt)
    mark_complete(ckpt, TrainerState("sft", 1, 1))
    expected = local.sft_step("train", IDS[1:5])
    expected_weights = local.full_state_dict()

    runtime = RayRuntime(cfg, world.splits)
    same = runtime.learner("sft", ckpt)
    same.load_state(ckpt)
    got = same.sft_step("train", IDS[1:5])
    assert got.loss == pytest.approx(expected.loss, rel=1e-6)
    assert got.grad_norm == pytest.approx(expected.grad_norm, rel=1e-5)
    for key, value in same.full_state_dict().items():  # Adam's moments came along
        torch.testing.assert_close(value, expected_weights[key], rtol=1e-5, atol=1e-7)
    runtime.shutdown()

    runtime = RayRuntime(_config(world, ranks=2), world.splits)
    other = runtime.learner("sft", ckpt)
    other.load_state(ckpt)  # 1-rank optimizer state, 2 ranks: weights only
    got = other.sft_step("train", IDS[1:5])
    assert got.loss == pytest.approx(expected.loss, rel=1e-5)  # the same weights
    assert got.lr == pytest.approx(expected.lr)  # the schedule went on from step 1
    ckpt2 = tmp_path / "ray2"
    other.save(ckpt2)
    mark_complete(ckpt2, TrainerState("sft", 2, 2))
    weights2 = other.full_state_dict()
    runtime.shutdown()

    back = LocalRuntime(local_cfg, world.splits).learner("sft", ckpt2)
    back.load_state(ckpt2)
    assert "loading the weights only" in caplog.text
    assert all(torch.equal(back.full_state_dict()[k], v) for k, v in weights2.items())
    assert back.engine.current_lr() == pytest.approx(local.engine.current_lr())
