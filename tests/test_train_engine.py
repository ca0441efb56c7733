"""The learner's two optimizer backends: same updates, one meaning of max_grad_norm,
weight decay spared on biases and norm weights, and a skipped step (the learner's
non-finite-loss path, or the engine's own non-finite-gradient skip) leaves no
gradient behind and keeps the lr schedule in step."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch
from transformers import AutoModelForImageTextToText

from r2dist.config import ModelConfig
from r2dist.models.loading import build_tiny
from r2dist.workers.train_engine import (
    DeepSpeedTrainEngine,
    OptimSpec,
    TorchTrainEngine,
    decays,
    lr_factor,
)

SPEC = OptimSpec(
    lr=1e-2,
    weight_decay=0.0,
    max_grad_norm=1.0,
    schedule="constant",
    warmup_steps=0,
    min_lr_ratio=0.0,
    total_steps=10,
    micro_steps_per_step=1,
)


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    corpus = ["<think>stop</think><answer>(1.0, 0.0)</answer> past v 3.2 a 0.1"] * 20
    return build_tiny(ModelConfig(), corpus, tmp_path_factory.mktemp("tiny"), seed=0)


def make_engine(backend: str, model_dir, spec: OptimSpec = SPEC):
    torch.manual_seed(0)
    model = AutoModelForImageTextToText.from_pretrained(str(model_dir))
    if backend == "torch":
        return TorchTrainEngine(model, spec)
    return DeepSpeedTrainEngine(model, spec, zero_stage=3, bf16=False, offload=False)


def loss_of(engine, ids: torch.Tensor) -> torch.Tensor:
    return (
        engine(input_ids=ids, attention_mask=torch.ones_like(ids))
        .logits.float()
        .logsumexp(-1)
        .mean()
    )


@pytest.mark.parametrize("backend", ["torch", "deepspeed"])
def test_skipped_step_leaves_no_gradient(backend, model_dir):
    batch_a = torch.randint(10, 200, (2, 12), generator=torch.Generator().manual_seed(1))
    batch_b = torch.randint(10, 200, (2, 12), generator=torch.Generator().manual_seed(2))

    clean = make_engine(backend, model_dir)
    clean.skip_step()  # the schedule advances in both runs
    clean.backward(loss_of(clean, batch_b))
    clean.step()
    expected = {k: v.clone() for k, v in clean.full_state_dict().items()}

    skipped = make_engine(backend, model_dir)
    skipped.backward(loss_of(skipped, batch_a))  # a step whose loss turned out bad
    skipped.skip_step()
    skipped.backward(loss_of(skipped, batch_b))
    skipped.step()
    got = skipped.full_state_dict()
    for name, value in expected.items():
        torch.testing.assert_close(got[name], value, rtol=1e-6, atol=1e-7, msg=name)


def test_torch_and_deepspeed_take_the_same_step(model_dir):
    ids = torch.randint(10, 200, (2, 12), generator=torch.Generator().manual_seed(3))
    engines = [make_engine(b, model_dir) for b in ("torch", "deepspeed")]
    norms = []
    for engine in engines:
        engine.backward(loss_of(engine, ids))
        norms.append(engine.step().grad_norm)
    assert norms[0] == pytest.approx(norms[1], rel=1e-4)
    a, b = (e.full_state_dict() for e in engines)
    # Adam's first step is about lr * g / |g|: where |g| is near eps, float noise in
    # the two reduction orders shows up at ~1e-5 of an lr of 1e-2. A wrong update
    # (a lost micro-batch, a missed step) moves weights by ~lr.
    for name in a:
        torch.testing.assert_close(a[name], b[name], rtol=0, atol=1e-4, msg=name)


def test_lr_schedules():
    cosine = OptimSpec(1.0, 0.0, 1.0, "cosine", 2, 0.1, 12, 1)
    assert lr_factor(cosine, 0) == pytest.approx(0.5)  # warm-up: (0 + 1) / 2
    assert lr_factor(cosine, 2) == pytest.approx(1.0)
    assert lr_factor(cosine, 7) == pytest.approx(0.1 + 0.9 * 0.5)  # half-way through the decay
    assert lr_factor(cosine, 12) == pytest.approx(0.1)
    linear = OptimSpec(1.0, 0.0, 1.0, "linear", 0, 0.0, 4, 1)
    assert [lr_factor(linear, s) for s in range(5)] == pytest.approx([1.0, 0.75, 0.5, 0.25, 0.0])
    with pytest.raises(ValueError, match="unknown lr schedule"):
        lr_factor(OptimSpec(1.0, 0.0, 1.0, "wobbly", 0, 0.0, 4, 1), 1)


def test_zero_max_grad_norm_means_no_clipping_on_both_backends(model_dir):
    # The torch backend used to clip to a norm of 0: every gradient zeroed, no update.
    spec = dataclasses.replace(SPEC, max_grad_norm=0.0)
    ids = torch.randint(10, 200, (2, 12), generator=torch.Generator().manual_seed(4))
    engines = [make_engine(b, model_dir, spec) for b in ("torch", "deepspeed")]
    before = {k: v.clone() for k, v in engines[0].full_state_dict().items()}
    for engine in engines:
        engine.backward(loss_of(engine, ids))
        assert not engine.step().skipped
    a, b = (e.full_state_dict() for e in engines)
    moved = max(float((a[k] - before[k]).abs().max()) for k in before)
    assert moved > 0.5 * spec.lr  # Adam's first step moves a weight by about lr
    # A tenth of lr: the float noise where |g| ~ eps (see above) reaches ~2e-4 on this batch.
    for name in a:
        torch.testing.assert_close(a[name], b[name], rtol=0, atol=spec.lr / 10, msg=name)


@pytest.mark.parametrize("backend", ["torch", "deepspeed"])
def test_weight_decay_spares_biases_and_norm_weights(backend, model_dir):
    spec = dataclasses.replace(SPEC, lr=0.1, weight_decay=0.5)
    engine = make_engine(backend, model_dir, spec)
    before = {k: v.clone() for k, v in engine.full_state_dict().items()}
    ids = torch.randint(10, 200, (2, 12), generator=torch.Generator().manual_seed(5))
    engine.backward(0.0 * loss_of(engine, ids))  # zero gradients: AdamW only decays
    engine.step()
    after = engine.full_state_dict()
    params = dict(engine.model.named_parameters())
    # Text-only input: the language model (and the tied lm_head) got a gradient.
    names = [n for n in params if n.startswith("model.language_model.")]
    spared = [n for n in names if not decays(n, params[n])]
    assert {
        "model.language_model.norm.weight",
        "model.language_model.layers.0.self_attn.q_proj.bias",
    } <= set(spared)
    assert "model.language_model.layers.0.mlp.up_proj.weight" not in spared
    for name in names:
        factor = 1.0 if name in spared else 1.0 - spec.lr * spec.weight_decay
        torch.testing.assert_close(
            after[name], before[name] * factor, rtol=1e-6, atol=1e-7, msg=name
        )


def test_decay_reads_the_full_shape_of_a_zero3_partitioned_parameter():
    partitioned = torch.nn.Parameter(torch.empty(0))  # what zero.Init leaves on a rank
    partitioned.ds_shape = torch.Size([64, 32])
    assert decays("model.language_model.layers.0.mlp.up_proj.weight", partitioned)
    assert not decays("model.visual.merger.ln_q.weight", torch.nn.Parameter(torch.ones(32)))
    assert not decays("model.visual.blocks.0.attn.qkv.bias", torch.nn.Parameter(torch.ones(3, 2)))


@pytest.mark.parametrize("backend", ["torch", "deepspeed"])
def test_non_finite_gradient_skip_is_reported_and_keeps_the_schedule(backend, model_dir):
    spec = dataclasses.replace(SPEC, schedule="linear", total_steps=4)
    batch_a = torch.randint(10, 200, (2, 12), generator=torch.Generator().manual_seed(6))
    batch_b = torch.randint(10, 200, (2, 12), generator=torch.Generator().manual_seed(7))

    clean = make_engine(backend, model_dir, spec)
    clean.skip_step()
    clean.backward(loss_of(clean, batch_b))
    assert not clean.step().skipped
    expected = {k: v.clone() for k, v in clean.full_state_dict().items()}

    overflow = make_engine(backend, model_dir, spec)
    overflow.backward(math.inf * loss_of(overflow, batch_a))  # a finite loss, inf gradients
    result = overflow.step()
    assert result.skipped and not math.isfinite(result.grad_norm)
    # DeepSpeed's own overflow skip leaves its scheduler behind; the engine moves it on.
    assert overflow.current_lr() == pytest.approx(spec.lr * lr_factor(spec, 1))
    overflow.backward(loss_of(overflow, batch_b))
    assert not overflow.step().skipped
    assert overflow.current_lr() == pytest.approx(spec.lr * lr_factor(spec, 2))
    got = overflow.full_state_dict()
    for name, value in expected.items():
        torch.testing.assert_close(got[name], value, rtol=1e-6, atol=1e-7, msg=name)
