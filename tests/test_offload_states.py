"""A colocated learner parks its ZeRO-3 partitions after each sync (real DeepSpeed on
the CPU accelerator, gloo): DeepSpeed must accept what is parked for the client
torch AdamW, and every path that reads the weights (a sync retried after a
rollout worker's restart, ``weights``, ``export``, ``save``) reloads them first
and gives what a learner that never parked gives."""

from __future__ import annotations

import pytest
import torch
from ray_fixtures import build_world, tiny_config
from safetensors.torch import load_file

from r2dist.workers.learner import Learner, LearnerSpec

IDS = ["s0", "s1", "s2", "s3"]


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("offload")
    splits, model = build_world(root, n=4)
    return root, splits, model


def make_learner(world, colocated: bool) -> Learner:
    root, splits, model = world
    cfg = tiny_config(
        root,
        learner={"backend": "deepspeed", "zero_stage": 3},
        ray={"colocate": colocated},
        rollout={"engine": "vllm" if colocated else "hf"},  # parks beside a vLLM engine only
    )
    return Learner(cfg, LearnerSpec("sft", model, splits))


def parked(learner: Learner) -> set:
    return set(learner.engine.engine.optimizer.offloaded_states)


def assert_same(got: dict[str, torch.Tensor], want: dict[str, torch.Tensor]) -> None:
    assert got.keys() == want.keys() and len(want) > 10
    for name, tensor in want.items():
        assert torch.equal(got[name], tensor), name


def test_parked_learner_syncs_exports_and_saves_what_an_unparked_one_does(world, tmp_path):
    colocated, plain = make_learner(world, True), make_learner(world, False)
    for learner in (colocated, plain):
        learner.sft_step("train", IDS)
    colocated.after_sync()
    assert {s.value for s in parked(colocated)} == {"lp_params", "lp_grads", "contiguous_grad_buffer"}
    colocated.before_sync()  # a sync retried after a rollout worker restarted
    assert not parked(colocated)
    colocated.after_sync()
    assert_same(colocated.full_state_dict(), plain.full_state_dict())
    assert not parked(colocated)
    colocated.after_sync()
    colocated.save(tmp_path / "parked")
    plain.save(tmp_path / "plain")
    assert not parked(colocated)
    assert_same(
        load_file(tmp_path / "parked" / "model.safetensors"), load_file(tmp_path / "plain" / "model.safetensors")
    )
    # Training goes on from the reloaded partitions exactly as without parking.
    colocated.after_sync()
    a, b = colocated.sft_step("train", IDS), plain.sft_step("train", IDS)
    assert a.loss == b.loss and a.grad_norm == b.grad_norm
    assert_same(colocated.full_state_dict(), plain.full_state_dict())
