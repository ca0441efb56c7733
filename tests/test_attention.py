"""``sdpa_gqa`` (r2dist.models.attention) against HF's ``sdpa`` on the tiny Qwen2.5-VL:
the same logits and gradients on a left-padded image batch, and the HF engine samples
the same tokens with it (greedy and seeded), bit for bit on CPU."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from ray_fixtures import build_world, tiny_config
from test_prefix_sharing import uneven_prompts

from r2dist.models.batching import generation_inputs
from r2dist.models.loading import load_model
from r2dist.rollout.base import SamplingParams
from r2dist.workers.rollout_worker import RolloutWorker

IDS = ["s0", "s1", "s2"]


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("attention")
    splits, model = build_world(root, n=3)
    cfg = tiny_config(root)
    # Grouped heads (4 query heads share 2 key/value heads), as in the local recipe.
    assert cfg.model.tiny.num_heads > cfg.model.tiny.num_kv_heads
    return root, splits, model, cfg


def with_attention(cfg, name: str):
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, attn_implementation=name))


def test_logits_and_gradients_equal_sdpa(world):
    root, splits, model_dir, cfg = world
    worker = RolloutWorker(cfg, model_dir, splits)
    inputs = generation_inputs(uneven_prompts(worker), worker.store.processor.pad_token_id)
    assert (inputs.attention_mask == 0).any()  # left padding: the masked path
    results = {}
    for name in ("sdpa", "sdpa_gqa"):
        model = load_model(model_dir, with_attention(cfg, name).model).train()
        assert model.config._attn_implementation == name
        logits = model(**inputs.as_kwargs()).logits
        loss = logits.float().log_softmax(-1)[..., 5].mean()
        loss.backward()
        grads = {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}
        results[name] = (logits.detach(), grads)
    (want, want_grads), (got, got_grads) = results["sdpa"], results["sdpa_gqa"]
    assert torch.equal(got, want)
    assert want_grads.keys() == got_grads.keys() and len(want_grads) > 10
    for name in want_grads:
        torch.testing.assert_close(got_grads[name], want_grads[name], rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize(
    "params",
    [SamplingParams(max_new_tokens=10, greedy=True), SamplingParams(temperature=1.0, max_new_tokens=10, seed=5)],
)
def test_the_engine_samples_the_same_tokens(world, params):
    root, splits, model_dir, cfg = world
    drawn = {}
    for name in ("sdpa", "sdpa_gqa"):
        worker = RolloutWorker(with_attention(cfg, name), model_dir, splits)
        assert worker.engine.model.config._attn_implementation == name
        groups = worker.engine.generate(uneven_prompts(worker), 3, params)
        drawn[name] = [(g.token_ids, g.logprobs) for group in groups for g in group]
    assert drawn["sdpa_gqa"] == drawn["sdpa"]
