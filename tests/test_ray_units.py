"""The Ray runtime's pure parts: row sharding, placement, floor rewards, the sync transport.

No Ray cluster here: the weight-sync test runs the real gloo group between
two plain processes.
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import socket

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from r2dist.config import Config, RewardConfig
from r2dist.runtime.placement import layout
from r2dist.runtime.reward_pool import floor_batch
from r2dist.sync.broadcast import SyncGroup, pull_weights, push_weights
from r2dist.sync.buckets import plan_buckets
from r2dist.sync.source import sync_plan
from r2dist.workers.distributed import saved_state_ranks, shard


@given(st.integers(0, 200), st.integers(1, 9))
def test_shards_cover_the_rows_in_order(n, world):
    parts = [shard(n, r, world) for r in range(world)]
    rows = [i for p in parts for i in range(p.start, p.stop)]
    assert rows == list(range(n))
    sizes = [p.stop - p.start for p in parts]
    assert max(sizes) - min(sizes) <= 1


def _cfg(**ray) -> Config:
    cfg = Config()
    cfg.learner.num_ranks, cfg.rollout.num_workers = 2, 3
    cfg.ray = dataclasses.replace(cfg.ray, **ray)
    return cfg


def test_separate_bundles_for_learners_then_rollouts():
    plan = layout(_cfg(num_gpus_per_learner=1, num_gpus_per_rollout=1))
    assert plan.learner_bundles == [0, 1] and plan.rollout_bundles == [2, 3, 4]
    assert plan.bundles[0] == {"CPU": 1.0, "GPU": 1} and plan.bundles[4] == {"CPU": 0.5, "GPU": 1}
    assert plan.total("GPU") == 5


def test_colocated_bundles_pair_rank_i_with_worker_i():
    plan = layout(_cfg(colocate=True, num_gpus_per_learner=0.5, num_gpus_per_rollout=0.5))
    assert plan.learner_bundles == [0, 1] and plan.rollout_bundles == [0, 1, 2]
    assert plan.bundles == [
        {"CPU": 1.5, "GPU": 1.0},
        {"CPU": 1.5, "GPU": 1.0},
        {"CPU": 0.5, "GPU": 0.5},
    ]


def test_an_empty_bundle_is_refused():
    with pytest.raises(ValueError, match="num_cpus_per"):
        layout(_cfg(num_cpus_per_rollout=0.0))


@pytest.mark.parametrize(("transform", "floor"), [("inv", 0.0), ("exp", 0.0), ("neg", -100.0)])
def test_floor_batch_scores_like_an_unparseable_answer(transform, floor):
    from r2dist.rewards.physics import score_batch

    cfg = RewardConfig(transform=transform)
    unparseable = score_batch(["no answer"] * 3, np.zeros((3, 6, 2)), np.ones(3), cfg)
    got = floor_batch(3, cfg)
    assert got.reward.tolist() == [floor] * 3 == unparseable.reward.tolist()
    assert got.format.tolist() == [0.0] * 3 and not got.valid.any()


def test_saved_state_ranks(tmp_path):
    assert saved_state_ranks(tmp_path) is None
    (tmp_path / "optimizer.pt").write_bytes(b"")
    assert saved_state_ranks(tmp_path) == ("torch", 1)
    ds = tmp_path / "deepspeed" / "state"
    ds.mkdir(parents=True)
    for r in range(2):
        (ds / f"zero_pp_rank_{r}_mp_rank_00_optim_states.pt").write_bytes(b"")
    assert saved_state_ranks(tmp_path) == ("deepspeed", 2)


def _model(seed: int) -> torch.nn.Module:
    torch.manual_seed(seed)
    m = torch.nn.Sequential(torch.nn.Embedding(50, 8), torch.nn.Linear(8, 8), torch.nn.LayerNorm(8))
    m[1].weight.data = m[1].weight.data.to(torch.float64)  # a second dtype in the plan
    return m


def _member(rank: int, port: int, out) -> None:
    group = SyncGroup("127.0.0.1", port, rank, 3, "gloo", 30.0, local_ip="127.0.0.1")
    model = _model(seed=rank)  # receivers start from other weights
    plan = sync_plan(model, bucket_mb=0.001)  # ~1 kB buckets: several of them
    if rank == 0:
        out.put(("sent", push_weights(model, plan, 7, group), len(plan)))
    else:
        got = pull_weights(group, plan, 7, current_version=0)
        ok = all(torch.equal(got[k], v) for k, v in _model(seed=0).state_dict().items())
        out.put(("received", ok, sorted(got) == sorted(n for n, _ in model.named_parameters())))


def test_bucketed_broadcast_reproduces_the_sender_exactly():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ctx = mp.get_context("spawn")
    out = ctx.Queue()
    procs = [ctx.Process(target=_member, args=(r, port, out)) for r in range(3)]
    for p in procs:
        p.start()
    results = sorted(out.get(timeout=60) for _ in procs)
    for p in procs:
        p.join(timeout=30)
    sent = results[2]
    expected = sum(
        s.nbytes
        for s in plan_buckets(
            [(n, p.shape, p.dtype) for n, p in _model(0).named_parameters()], 1048
        )
    )
    assert sent[1] == expected and sent[2] > 1
    assert results[0] == results[1] == ("received", True, True)


def test_weights_have_one_name_per_meaning():
    """``full_state_dict``: the consolidated tensors, from every learner form;
    ``sync_source``: what the controller hands a rollout's ``load_weights``, from
    either runtime's learner (tensors in one process, a handle across processes)."""
    from r2dist.runtime.actors import LearnerActor
    from r2dist.runtime.learner_group import LearnerGroup
    from r2dist.workers.learner import Learner

    for cls in (Learner, LearnerActor, LearnerGroup):
        assert callable(cls.full_state_dict) and not hasattr(cls, "weights"), cls
    for cls in (Learner, LearnerGroup):
        assert callable(cls.sync_source), cls
