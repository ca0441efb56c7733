"""Learner forwards with each prompt run once for its group (r2dist.models.shared_prefix)
against the plain forward of prompt + response per row: the same log-probs and the same
gradients, on prompts of different lengths with images, responses of different lengths."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from ray_fixtures import build_world, tiny_config
from test_prefix_sharing import uneven_prompts

from r2dist.algo import chunked_logprobs
from r2dist.models.batching import sequence_batch
from r2dist.models.loading import load_model
from r2dist.models.shared_prefix import shared_prefix_batch, shared_prefix_logits
from r2dist.recipes import RecipeError, load_config
from r2dist.workers.learner import GRPOBatch, Learner, LearnerSpec
from r2dist.workers.rollout_worker import RolloutWorker


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("shared_prefix")
    splits, model_dir = build_world(root, n=3)
    cfg = tiny_config(root)
    worker = RolloutWorker(cfg, model_dir, splits)
    prompts = uneven_prompts(worker)
    gen = torch.Generator().manual_seed(0)
    row_prompt = [0, 0, 0, 1, 1, 2, 2, 2, 2]  # groups of different sizes
    responses = [torch.randint(5, 200, (int(n),), generator=gen).tolist() for n in torch.randint(1, 9, (9,), generator=gen)]
    return cfg, model_dir, worker, prompts, row_prompt, responses, splits


def logprobs_and_grads(model, logits_fn, targets, mask):
    model.zero_grad()
    logp = chunked_logprobs(logits_fn(), targets, 0.7, chunk=5)
    (logp * mask).sum().backward()
    return logp.detach(), {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}


@pytest.mark.parametrize("attn", ["sdpa", "sdpa_gqa"])
def test_shared_prefix_equals_the_plain_forward(world, attn):
    cfg, model_dir, worker, prompts, row_prompt, responses, _ = world
    model = load_model(model_dir, dataclasses.replace(cfg.model, attn_implementation=attn)).train()
    pad = worker.store.processor.pad_token_id
    plain = sequence_batch([prompts[g] for g in row_prompt], responses, pad)
    shared = shared_prefix_batch(prompts, row_prompt, responses, pad)
    assert torch.equal(shared.response_ids, plain.response_ids) and torch.equal(shared.response_mask, plain.response_mask)
    assert shared.num_tokens < plain.num_tokens
    want, want_grads = logprobs_and_grads(
        model, lambda: model(**plain.model_kwargs()).logits, plain.response_ids, plain.response_mask
    )
    got, got_grads = logprobs_and_grads(
        model, lambda: shared_prefix_logits(model, shared), shared.response_ids, shared.response_mask
    )
    m = plain.response_mask
    torch.testing.assert_close(got[m], want[m], rtol=1e-5, atol=1e-5)
    assert want_grads.keys() == got_grads.keys() and len(want_grads) > 10
    for name in want_grads:
        torch.testing.assert_close(got_grads[name], want_grads[name], rtol=1e-4, atol=1e-6, msg=name)


def test_the_vision_tower_runs_once_per_prompt(world):
    cfg, model_dir, worker, prompts, row_prompt, responses, _ = world
    model = load_model(model_dir, cfg.model)
    seen: list[int] = []
    hook = model.model.visual.register_forward_hook(lambda m, args, out: seen.append(args[0].shape[0]))
    try:
        with torch.no_grad():
            shared_prefix_logits(model, shared_prefix_batch(prompts, row_prompt, responses, 0))
    finally:
        hook.remove()
    assert seen == [sum(p.pixel_values.shape[0] for p in prompts)]


def test_an_empty_response_is_refused(world):
    _, _, _, prompts, _, _, _ = world
    with pytest.raises(ValueError, match="no tokens"):
        shared_prefix_batch(prompts[:1], [0, 0], [[5], []], 0)


# ----------------------------------------------------------------- the learner with it on


IDS = ["s0", "s0", "s0", "s1", "s1", "s1", "s2", "s2", "s2"]  # prompt-major, G = 3
GROUPED = GRPOBatch(
    "train", IDS, [[120, 130, 7], [140], [150, 160, 170, 7], [180, 7], [190], [200, 210, 220, 230, 7], [7], [240, 7], [250]]
)
ADVANTAGES = torch.tensor([1.0, -0.5, -0.5, 0.25, -0.75, 0.5, 0.1, -0.2, 0.1])


def learner_with(world, backend: str, sharing: bool, rows: int) -> Learner:
    cfg, model_dir, *_, splits = world
    cfg = dataclasses.replace(
        cfg,
        learner=dataclasses.replace(cfg.learner, backend=backend, prefix_sharing=sharing),
        grpo=dataclasses.replace(cfg.grpo, micro_batch_size=rows),
    )
    return Learner(cfg, LearnerSpec("grpo", model_dir, splits, ref_path=model_dir))


@pytest.mark.parametrize("backend", ["torch", "deepspeed"])
def test_the_learner_with_prefix_sharing_gives_the_same_log_probs_loss_and_gradient(world, backend):
    plain = learner_with(world, backend, False, 3)
    shared = learner_with(world, backend, True, 6)  # two groups a forward: [[s0, s1], [s2]]
    plan = shared._grpo_micro_batches(GROUPED)
    assert [rows for rows, _, _ in plan] == [[0, 1, 2, 3, 4, 5], [6, 7, 8]]
    ref = plain.logprobs(GROUPED, reference=True)
    for got, want in zip(shared.logprobs(GROUPED, reference=True), ref, strict=True):
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
    a = plain.grpo_update(GROUPED, None, ref, ADVANTAGES)
    b = shared.grpo_update(GROUPED, None, ref, ADVANTAGES)
    for key in ("loss", "grad_norm", "kl", "entropy", "pg_loss"):
        assert getattr(b, key) == pytest.approx(getattr(a, key), rel=1e-4, abs=1e-7), key


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["model.gradient_checkpointing=true"], "gradient_checkpointing"),
        (["grpo.micro_batch_tokens=4096"], "micro_batch_tokens"),
    ],
)
def test_prefix_sharing_refuses_what_it_cannot_run_with(overrides, message):
    with pytest.raises(RecipeError, match=rf"learner\.prefix_sharing.*{message}"):
        load_config("local", ["learner.prefix_sharing=true", *overrides])
