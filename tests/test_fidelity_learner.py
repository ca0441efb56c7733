"""The learner models what was sampled and keeps its books: log-probs (policy, old,
reference) and entropy at ``rollout.temperature``; every skipped step counted and
the lr schedule kept in step; ``model.freeze_vision`` freezes the vision tower."""

from __future__ import annotations

import math

import pytest
import torch
from ray_fixtures import build_world, tiny_config

import r2dist.workers.learner as learner_module
from r2dist.algo import grpo_loss, kl_penalty
from r2dist.models.batching import sequence_batch
from r2dist.recipes import RecipeError, load_config
from r2dist.workers.learner import GRPOBatch, Learner, LearnerSpec
from r2dist.workers.train_engine import lr_factor

IDS = ["s0", "s1"]
BATCH = GRPOBatch("train", IDS, [[120, 130, 140], [150, 160]])
ADVANTAGES = torch.tensor([1.0, -1.0])


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("fidelity")
    splits, model = build_world(root, n=4)
    return root, splits, model


def make_learner(world, stage: str = "grpo", backend: str = "torch", **sections) -> Learner:
    root, splits, model = world
    cfg = tiny_config(root, learner={"backend": backend}, **sections)
    return Learner(cfg, LearnerSpec(stage, model, splits, ref_path=model if stage == "grpo" else None))


def by_hand(learner: Learner, model, temperature: float):
    """Per-row log-probs and the [tokens] entropies of BATCH's responses at ``temperature``,
    from every position's logits of one forward of ``model`` outside the learner."""
    prompts = learner.store.encode("train", IDS)
    micro = sequence_batch(prompts, BATCH.response_ids, learner.pad_id, learner.device)
    with torch.no_grad():
        logits = model(**{**micro.model_kwargs(), "logits_to_keep": 0}).logits
    log_p = torch.log_softmax(logits[:, :-1].double() / temperature, dim=-1)
    picked = log_p.gather(-1, micro.input_ids[:, 1:, None]).squeeze(-1).float()
    entropy = -(log_p.exp() * log_p).sum(-1).float()
    # Response token j of row i is input_ids[i, len(prompt) + j], predicted at the position before.
    spans = [
        slice(len(p.input_ids) - 1, len(p.input_ids) - 1 + len(r))
        for p, r in zip(prompts, BATCH.response_ids, strict=True)
    ]
    rows = [picked[i, span] for i, span in enumerate(spans)]
    return rows, torch.cat([entropy[i, span] for i, span in enumerate(spans)])


def assert_rows_close(got, want) -> None:
    for g, w in zip(got, want, strict=True):
        torch.testing.assert_close(g, w.cpu(), rtol=0, atol=2e-5)


def test_policy_old_and_reference_logprobs_and_entropy_are_tempered(world):
    learner = make_learner(world, rollout={"temperature": 0.5})
    policy, entropy = by_hand(learner, learner.engine.model, 0.5)
    untempered, _ = by_hand(learner, learner.engine.model, 1.0)
    reference, _ = by_hand(learner, learner.reference, 0.5)
    assert max(float((a - b).abs().max()) for a, b in zip(policy, untempered, strict=True)) > 1e-2
    assert_rows_close(learner.logprobs(BATCH), policy)  # old log-probs (num_iterations > 1)
    assert_rows_close(learner.logprobs(BATCH, reference=True), reference)
    # The update's own forward: with old = the tempered log-probs the ratio is 1, the
    # entropy is that of softmax(z / 0.5), and the KL is k3 of the tempered policy
    # against the reference given (here the untempered log-probs, to tell them apart).
    stats = learner.grpo_update(
        BATCH, [p.cpu() for p in policy], [u.cpu() for u in untempered], ADVANTAGES
    )
    assert stats.ratio_mean == pytest.approx(1.0, abs=1e-5)
    assert stats.entropy == pytest.approx(float(entropy.mean()), abs=1e-5)
    kl = kl_penalty(torch.cat(policy), torch.cat(untempered), "k3").mean()
    assert kl > 1e-3 and stats.kl == pytest.approx(float(kl), rel=1e-4)


@pytest.mark.parametrize("backend", ["torch", "deepspeed"])
def test_a_non_finite_gradient_norm_is_a_counted_skip(world, backend, monkeypatch):
    learner = make_learner(world, backend=backend)
    before = {k: v.clone() for k, v in learner.full_state_dict().items()}
    backward = learner.engine.backward
    # A finite loss whose gradients overflow: only the engine's norm check can see it.
    monkeypatch.setattr(learner.engine, "backward", lambda loss: backward(loss * math.inf))
    stats = learner.grpo_update(BATCH, None, learner.logprobs(BATCH, reference=True), ADVANTAGES)
    assert stats.skipped and learner.skipped_steps == 1
    assert learner.engine.current_lr() == pytest.approx(
        learner.spec.lr * lr_factor(learner.spec, 1)
    )
    for name, value in learner.full_state_dict().items():
        torch.testing.assert_close(value, before[name], rtol=0, atol=0, msg=name)


def test_sft_counts_a_non_finite_gradient_norm(world, monkeypatch):
    learner = make_learner(world, stage="sft")
    backward = learner.engine.backward
    monkeypatch.setattr(learner.engine, "backward", lambda loss: backward(loss * math.inf))
    assert learner.sft_step("train", IDS).skipped and learner.skipped_steps == 1


def test_a_skipped_iteration_keeps_the_others_and_the_schedule(world, monkeypatch):
    learner = make_learner(
        world, algorithm={"num_iterations": 2}, grpo={"steps": 2, "schedule": "linear"}
    )
    calls: list[int] = []

    def first_loss_nan(*args, **kwargs):
        loss, parts = grpo_loss(*args, **kwargs)
        calls.append(1)
        return (loss * math.nan if len(calls) == 1 else loss), parts

    old, ref = learner.logprobs(BATCH), learner.logprobs(BATCH, reference=True)
    before = {k: v.clone() for k, v in learner.full_state_dict().items()}
    monkeypatch.setattr(learner_module, "grpo_loss", first_loss_nan)
    stats = learner.grpo_update(BATCH, old, ref, ADVANTAGES)
    # Iteration 1 skipped, iteration 2 still stepped: two schedule steps of the four
    # (2 GRPO steps x 2 iterations) that stage_optim_spec and resume count.
    assert len(calls) == 2 and learner.skipped_steps == 1 and not stats.skipped
    assert learner.engine.scheduler.last_epoch == 2
    assert learner.engine.current_lr() == pytest.approx(
        learner.spec.lr * lr_factor(learner.spec, 2)
    )
    assert any(not torch.equal(v, before[k]) for k, v in learner.full_state_dict().items())


@pytest.mark.parametrize("backend", ["torch", "deepspeed"])
def test_freeze_vision_trains_the_language_model_only(world, backend):
    learner = make_learner(world, stage="sft", backend=backend, model={"freeze_vision": True})
    before = {k: v.clone() for k, v in learner.full_state_dict().items()}
    learner.sft_step("train", IDS)
    after = learner.full_state_dict()
    vision = [k for k in before if k.startswith("model.visual.")]
    assert any(".merger." in k for k in vision) and any(".blocks." in k for k in vision)
    for name in vision:
        torch.testing.assert_close(after[name], before[name], rtol=0, atol=0, msg=name)
    text = [k for k in before if k.startswith("model.language_model.")]
    assert all(not torch.equal(after[k], before[k]) for k in text if k.endswith("q_proj.weight"))


def test_learner_optimizer_is_no_longer_a_key():
    with pytest.raises(RecipeError, match="learner.optimizer"):
        load_config("local", ["learner.optimizer=adamw"])
