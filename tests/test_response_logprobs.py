"""Logits at response positions only, read in chunks: the learner's SFT loss, GRPO loss
and gradient equal those computed from every position's logits (the computation it
replaced), on both backends (ZeRO-3 gathers the lm_head through its module hooks)."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from ray_fixtures import build_world, tiny_config

from r2dist.algo import grpo_loss, token_logprobs
from r2dist.models.batching import sequence_batch
from r2dist.models.loading import load_policy
from r2dist.workers.learner import GRPOBatch, Learner, LearnerSpec

IDS = ["s0", "s1", "s2"]
BATCH = GRPOBatch("train", IDS, [[120, 130, 140, 7], [150, 160], [170, 180, 190]])
ADVANTAGES = torch.tensor([1.0, -0.5, 0.25])


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("response_logprobs")
    splits, model = build_world(root, n=4)
    return root, splits, model


def make_learner(world, stage: str, backend: str) -> Learner:
    root, splits, model = world
    # One row per micro-batch (accumulation), a chunk smaller than a response.
    cfg = tiny_config(
        root,
        learner={"backend": backend, "logprob_chunk": 3},
        rollout={"temperature": 0.7},
        grpo={"micro_batch_size": 1},
        sft={"micro_batch_size": 1, "batch_size": 3},
    )
    return Learner(cfg, LearnerSpec(stage, model, splits, ref_path=model if stage == "grpo" else None))


def full_logits_batch(learner: Learner, model_dir, responses):
    """Every position's logits of a fresh copy of the initial policy, the target ids and
    the [N, L-1] response mask written from the prompt and response lengths."""
    prompts = learner.store.encode("train", IDS)
    micro = sequence_batch(prompts, responses, learner.pad_id)
    model = load_policy(model_dir, learner.cfg.model).train()
    logits = model(**{**micro.model_kwargs(), "logits_to_keep": 0}).logits
    mask = torch.zeros(micro.input_ids[:, 1:].shape, dtype=torch.bool)
    for i, (p, r) in enumerate(zip(prompts, responses, strict=True)):
        mask[i, len(p.input_ids) - 1 : len(p.input_ids) - 1 + len(r)] = True
    return model, logits[:, :-1], micro.input_ids[:, 1:], mask


def grad_norm(model) -> float:
    norms = [p.grad.norm() for p in model.parameters() if p.grad is not None]
    return float(torch.linalg.vector_norm(torch.stack(norms)))


@pytest.mark.parametrize("backend", ["torch", "deepspeed"])
def test_grpo_update_loss_and_gradient_equal_the_full_logit_ones(world, backend):
    learner = make_learner(world, "grpo", backend)
    ref = learner.logprobs(BATCH, reference=True)
    model, logits, targets, mask = full_logits_batch(learner, world[2], BATCH.response_ids)
    logp = token_logprobs(logits, targets, 0.7)
    ref_full = torch.zeros(mask.shape)
    ref_full[mask] = torch.cat(ref)
    cfg = learner.cfg
    loss, parts = grpo_loss(
        logp, logp.detach(), ref_full, ADVANTAGES, mask, cfg.algorithm,
        norm_length=cfg.rollout.max_new_tokens, global_num_seqs=3,
        global_num_tokens=sum(len(r) for r in BATCH.response_ids),
    )  # fmt: skip
    loss.backward()
    stats = learner.grpo_update(BATCH, None, ref, ADVANTAGES)
    assert stats.loss == pytest.approx(float(loss), rel=1e-5, abs=1e-7)
    assert stats.kl == pytest.approx(float(parts["kl"]), rel=1e-4, abs=1e-8)
    assert stats.grad_norm == pytest.approx(grad_norm(model), rel=1e-4)


@pytest.mark.parametrize("backend", ["torch", "deepspeed"])
def test_sft_loss_and_gradient_equal_full_logit_cross_entropy(world, backend):
    learner = make_learner(world, "sft", backend)
    tok = learner.store.processor
    responses = [
        tok.encode_response(learner.store.sft_target(s))
        for s in learner.store.samples("train", IDS)
    ]
    model, logits, targets, mask = full_logits_batch(learner, world[2], responses)
    loss = F.cross_entropy(logits[mask], targets[mask])  # untempered, as SFT is
    loss.backward()
    stats = learner.sft_step("train", IDS)
    assert stats.tokens == int(mask.sum())
    assert stats.loss == pytest.approx(float(loss), rel=1e-5)
    assert stats.grad_norm == pytest.approx(grad_norm(model), rel=1e-4)
