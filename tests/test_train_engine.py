"""The learner's two optimizer backends: same updates, and a skipped step leaves
no gradient behind (the non-finite-loss path)."""

from __future__ import annotations

import pytest
import torch
from transformers import AutoModelForImageTextToText

from r2dist.config import ModelConfig
from r2dist.models.loading import build_tiny
from r2dist.workers.train_engine import (
    DeepSpeedTrainEngine,
    OptimSpec,
    TorchTrainEngine,
    lr_factor,
)

SPEC = OptimSpec(
    lr=1e-2, weight_decay=0.0, max_grad_norm=1.0, schedule="constant",
    warmup_steps=0, min_lr_ratio=0.0, total_steps=10, micro_steps_per_step=1,
)


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    corpus = ["<think>stop</think><answer>(1.0, 0.0)</answer> past v 3.2 a 0.1"] * 20
    return build_tiny(ModelConfig(), corpus, tmp_path_factory.mktemp("tiny"), seed=0)


def make_engine(backend: str, model_dir):
    torch.manual_seed(0)
    model = AutoModelForImageTextToText.from_pretrained(str(model_dir))
    if backend == "torch":
        return TorchTrainEngine(model, SPEC)
    return DeepSpeedTrainEngine(model, SPEC, zero_stage=3, bf16=False, offload=False)


def loss_of(engine, ids: torch.Tensor) -> torch.Tensor:
    return engine(input_ids=ids, attention_mask=torch.ones_like(ids)).logits.float().logsumexp(-1).mean()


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
        norms.append(engine.step())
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
