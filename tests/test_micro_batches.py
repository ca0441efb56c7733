"""Micro-batch plans: every rank runs the same number of forwards, covers its own
contiguous rows once, and a token budget bounds each forward's padded tokens."""

from __future__ import annotations

import copy

import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from learner_batch import ADVANTAGES, BATCH, IDS
from ray_fixtures import build_world, tiny_config

import r2dist.workers.learner as learner_module
from r2dist.models.batching import sequence_batch
from r2dist.workers.distributed import rows_or_dummy, shard
from r2dist.workers.learner import GRPOBatch, Learner, LearnerSpec
from r2dist.workers.micro_batches import micro_batches, token_shard

LENGTHS = st.lists(st.integers(1, 300), min_size=0, max_size=80)


def covered(plan: list[list[int]]) -> list[int]:
    return sorted(i for rows in plan for i in rows)


@given(st.integers(0, 200), st.integers(1, 16), st.integers(1, 9))
def test_fixed_rows_every_rank_runs_the_same_number_of_forwards(n, micro, world):
    plans = [micro_batches([5] * n, r, world, micro) for r in range(world)]
    assert len({len(p) for p in plans}) == 1
    for r, plan in enumerate(plans):
        assert covered(plan) == list(range(n))[shard(n, r, world)]
        assert all(len(rows) <= micro for rows in plan)


def test_one_rank_is_the_single_process_chunking():
    assert micro_batches([5] * 7, 0, 1, 3) == [[0, 1, 2], [3, 4, 5], [6]]
    assert micro_batches([], 0, 1, 3) == []


def test_a_rank_without_rows_forwards_row_0_with_weight_0():
    # 3 rows over 4 ranks: rank 3 has none, but must still forward once.
    assert micro_batches([5] * 3, 3, 4, 2) == [[]]
    assert rows_or_dummy([]) == ([0], 0.0)
    assert rows_or_dummy([1, 2]) == ([1, 2], 1.0)


@given(LENGTHS, st.integers(1, 2000), st.integers(1, 5))
def test_token_plans_cover_contiguous_shares_within_the_budget(lengths, budget, world):
    plans = [micro_batches(lengths, r, world, 4, budget) for r in range(world)]
    assert len({len(p) for p in plans}) == 1
    rows = [covered(p) for p in plans]
    assert [i for r in rows for i in r] == list(range(len(lengths)))  # contiguous, in rank order
    for plan in plans:
        for batch in plan:
            padded = len(batch) * max(lengths[i] for i in batch) if batch else 0
            assert len(batch) == 1 or padded <= budget


def test_token_shares_balance_tokens_not_rows():
    # One long group then short ones: equal row counts would give rank 0 3x the tokens.
    lengths = [300] * 4 + [100] * 4
    assert [token_shard(lengths, r, 2) for r in range(2)] == [slice(0, 3), slice(3, 8)]
    assert [shard(8, r, 2) for r in range(2)] == [slice(0, 4), slice(4, 8)]


def test_packing_groups_rows_of_similar_length():
    lengths = [10, 90, 12, 88, 11, 91]
    # Longest first: 91, 90, 88 fit 3 x 91 <= 300; then 12, 11, 10.
    assert micro_batches(lengths, 0, 1, 2, 300) == [[1, 3, 5], [0, 2, 4]]


# ----------------------------------------------------------------- the learner on both plans

@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("micro_batches")
    splits, model = build_world(root, n=4)
    return root, splits, model


def learner_with(world, stage: str, backend: str, rows: int, tokens: int) -> Learner:
    root, splits, model = world
    plan = {"micro_batch_size": rows, "micro_batch_tokens": tokens}
    cfg = tiny_config(root, learner={"backend": backend}, grpo=plan, sft={**plan, "batch_size": 4})
    return Learner(cfg, LearnerSpec(stage, model, splits, ref_path=model if stage == "grpo" else None))


def test_a_token_budget_packs_several_rows_per_forward(world):
    learner = learner_with(world, "grpo", "torch", 4, 110)
    plan = learner._grpo_micro_batches(BATCH)
    # Prompts of 47 tokens, rows of 48-52: the two longest fit 110 padded tokens, not three.
    assert [rows for rows, _, _ in plan] == [[0, 2], [1, 3]]
    assert [micro.num_tokens for _, _, micro in plan] == [2 * 52, 2 * 49]


@pytest.mark.parametrize("backend", ["torch", "deepspeed"])
def test_token_budget_gives_the_fixed_micro_batch_loss_and_gradient(world, backend):
    fixed = learner_with(world, "grpo", backend, 3, 0)
    packed = learner_with(world, "grpo", backend, 3, 110)  # [[0, 2], [1, 3]], not [[0, 1, 2], [3]]
    ref = fixed.logprobs(BATCH, reference=True)
    for got, want in zip(packed.logprobs(BATCH, reference=True), ref, strict=True):
        torch.testing.assert_close(got, want, rtol=0, atol=1e-6)
    a = fixed.grpo_update(BATCH, None, ref, ADVANTAGES)
    b = packed.grpo_update(BATCH, None, ref, ADVANTAGES)
    for key in ("loss", "grad_norm", "kl", "entropy", "pg_loss"):
        assert getattr(b, key) == pytest.approx(getattr(a, key), rel=1e-5, abs=1e-8), key


def test_sft_token_budget_gives_the_fixed_micro_batch_loss_and_gradient(world):
    a = learner_with(world, "sft", "torch", 1, 0).sft_step("train", IDS)
    b = learner_with(world, "sft", "torch", 1, 10_000).sft_step("train", IDS)  # one forward, not 4
    assert (b.loss, b.grad_norm) == pytest.approx((a.loss, a.grad_norm), rel=1e-5)


def test_a_step_builds_its_micro_batches_once_for_every_pass(world, monkeypatch):
    learner = learner_with(world, "grpo", "torch", 2, 0)
    built: list[int] = []

    def counted(prompts, responses, pad_id):
        built.append(len(prompts))
        return sequence_batch(prompts, responses, pad_id)

    monkeypatch.setattr(learner_module, "sequence_batch", counted)
    ref = learner.logprobs(BATCH, reference=True)
    # Ray hands every call its own copy of the batch: recognised by value.
    old = learner.logprobs(copy.deepcopy(BATCH))
    learner.grpo_update(copy.deepcopy(BATCH), old, ref, ADVANTAGES)
    assert built == [2, 2]  # two micro-batches, built for the first pass only
    learner.logprobs(GRPOBatch("train", IDS, [[120, 7]] * 4), reference=True)  # the next step
    assert built == [2, 2, 2, 2]
