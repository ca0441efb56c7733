"""``learner.mixed_precision=bfloat16``: the learner's forwards run in bfloat16 under
torch.autocast while its weights, gradients and optimizer state stay float32, and
the losses stay those of the float32 step within bfloat16's rounding."""

from __future__ import annotations

import pytest
import torch
from learner_batch import ADVANTAGES, BATCH, IDS
from ray_fixtures import build_world, tiny_config

from r2dist.recipes import load_config
from r2dist.validate import RecipeError
from r2dist.workers.learner import Learner, LearnerSpec


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("mixed_precision")
    splits, model = build_world(root, n=4)
    return root, splits, model


def learner(world, stage: str, precision: str, backend: str = "torch") -> Learner:
    root, splits, model = world
    cfg = tiny_config(root, learner={"backend": backend, "mixed_precision": precision})
    return Learner(cfg, LearnerSpec(stage, model, splits, ref_path=model if stage == "grpo" else None))


def linear_output_dtypes(model: torch.nn.Module) -> tuple[list[tuple[bool, torch.dtype]], list]:
    """Records (is the LM head, output dtype) of every nn.Linear call while the hooks are in place."""
    seen: list[tuple[bool, torch.dtype]] = []
    head = model.get_output_embeddings()
    hooks = [
        m.register_forward_hook(lambda m, _i, out: seen.append((m is head, out.dtype)))
        for m in model.modules()
        if isinstance(m, torch.nn.Linear)
    ]
    return seen, hooks


@pytest.mark.parametrize("backend", ["torch", "deepspeed"])
def test_bfloat16_sft_computes_in_bfloat16_and_keeps_float32_weights(world, backend):
    full = learner(world, "sft", "none", backend).sft_step("train", IDS)
    mixed = learner(world, "sft", "bfloat16", backend)
    seen, hooks = linear_output_dtypes(mixed.engine.model)
    stats = mixed.sft_step("train", IDS)
    for hook in hooks:
        hook.remove()
    # Every linear in bfloat16 but the LM head, which the loss reads: float32.
    assert set(seen) == {(False, torch.bfloat16), (True, torch.float32)}
    params = list(mixed.engine.model.parameters())
    assert {p.dtype for p in params} == {torch.float32}
    # The same step within bfloat16's rounding (8 bits of mantissa).
    assert stats.loss == pytest.approx(full.loss, rel=2e-2)
    assert stats.grad_norm == pytest.approx(full.grad_norm, rel=5e-2)


def test_float32_is_the_default_and_computes_in_float32(world):
    plain = learner(world, "sft", "none")
    seen, hooks = linear_output_dtypes(plain.engine.model)
    plain.sft_step("train", IDS)
    for hook in hooks:
        hook.remove()
    assert {dtype for _, dtype in seen} == {torch.float32}


def test_bfloat16_grpo_log_probs_and_update_match_float32(world):
    full, mixed = learner(world, "grpo", "none"), learner(world, "grpo", "bfloat16")
    ref_full = full.logprobs(BATCH, reference=True)
    ref_mixed = mixed.logprobs(BATCH, reference=True)
    for a, b in zip(ref_mixed, ref_full, strict=True):
        assert a.dtype == torch.float32  # log-probs are taken in float32 from the bfloat16 logits
        torch.testing.assert_close(a, b, rtol=0, atol=0.1)
    a = full.grpo_update(BATCH, None, ref_full, ADVANTAGES)
    b = mixed.grpo_update(BATCH, None, ref_mixed, ADVANTAGES)
    assert b.pg_loss == pytest.approx(a.pg_loss, rel=5e-2, abs=1e-3)
    assert b.grad_norm == pytest.approx(a.grad_norm, rel=5e-2)


def test_mixed_precision_over_bfloat16_weights_or_of_another_dtype_is_refused():
    with pytest.raises(RecipeError, match="'learner.mixed_precision'.*does nothing with model.dtype=bfloat16"):
        load_config("local", ["model.dtype=bfloat16", "learner.mixed_precision=bfloat16"])
    with pytest.raises(RecipeError, match="'learner.mixed_precision'.*one of 'none', 'bfloat16'"):
        load_config("local", ["learner.mixed_precision=float16"])
