"""Every tensor the learner and the HF engine build lives on their model's device.

There is no GPU here, so the models go to PyTorch's ``meta`` device, which,
like CUDA, refuses an op that mixes its tensors with CPU tensors ("Tensor on
device cpu is not on the expected device meta"). Meta tensors hold no values,
and Qwen2.5-VL reads ``image_grid_thw``'s values in its forward, so the model's
forward is replaced by a check that every input is on the model's device and
returns meta logits of the right shape; the learner's own math then runs on
them up to the point where values would first be read, where a wrapper around
the loss (or log-prob, or ``generate``) call checks every tensor it is given
and raises ``ReachedOnDevice``. A learner that fed a CPU batch, mask, log-prob
or advantage to the model fails before that point, as it would on a GPU.

(PyTorch's ``lazy`` device computes real values on the CPU build, but its
multi-output views and ``as_strided`` break inside Qwen2.5-VL's vision tower.)
"""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch
from ray_fixtures import build_world, tiny_config

import r2dist.workers.learner as learner_module
from r2dist.rollout.base import SamplingParams
from r2dist.workers.learner import GRPOBatch, Learner, LearnerSpec
from r2dist.workers.rollout_worker import RolloutWorker

META = torch.device("meta")
IDS = ["s0", "s1", "s2"]
RESPONSES = [[120, 130, 140], [150], [160, 170]]


class ReachedOnDevice(Exception):
    """The call under test got all its tensors on the model's device."""


def _stop_at(monkeypatch, name: str) -> None:
    """Replace ``r2dist.workers.learner.<name>`` by a device check that stops the step."""

    def check(*args, **kwargs):
        _on_meta([a for a in (*args, *kwargs.values()) if isinstance(a, torch.Tensor)])
        raise ReachedOnDevice(name)

    monkeypatch.setattr(learner_module, name, check)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("device")
    splits, model = build_world(root, n=4)
    cfg = tiny_config(root, learner={"backend": "torch"}, grpo={"micro_batch_size": 2})
    return cfg, splits, model


def _on_meta(tensors) -> None:
    assert tensors and all(t.device == META for t in tensors), [t.device for t in tensors]


def _checked_forward(model: torch.nn.Module, monkeypatch) -> None:
    """``model`` on meta, its forward a device check that returns meta logits at the
    positions asked for (``logits_to_keep``: [N, R] positions)."""
    model.to(META)
    vocab = model.config.text_config.vocab_size

    def forward(**kwargs):
        _on_meta([v for v in kwargs.values() if isinstance(v, torch.Tensor)])
        rows, length = kwargs["logits_to_keep"].shape
        return SimpleNamespace(
            logits=torch.zeros(rows, length, vocab, device=META, requires_grad=True)
        )

    monkeypatch.setattr(model, "forward", forward)


@pytest.fixture
def meta_learner(world, monkeypatch) -> Learner:
    cfg, splits, model = world
    learner = Learner(cfg, LearnerSpec("grpo", model, splits, ref_path=model))
    _checked_forward(learner.engine.model, monkeypatch)
    _checked_forward(learner.reference, monkeypatch)
    return learner


def test_sft_step_feeds_the_model_on_its_device(meta_learner, monkeypatch):
    _stop_at(monkeypatch, "sft_loss")  # given the log-probs and the response mask
    with pytest.raises(ReachedOnDevice):
        meta_learner.sft_step("train", IDS)


@pytest.mark.parametrize("reference", [False, True])
def test_logprobs_feed_the_model_on_its_device(meta_learner, monkeypatch, reference):
    _stop_at(monkeypatch, "chunked_logprobs")  # given the logits and the target ids
    with pytest.raises(ReachedOnDevice):
        meta_learner.logprobs(GRPOBatch("train", IDS, RESPONSES), reference=reference)


def test_grpo_update_puts_every_loss_input_on_the_device(meta_learner, monkeypatch):
    _stop_at(monkeypatch, "grpo_loss")  # logp, old, ref, advantages, mask
    # As the controller sends them: per-row log-probs and advantages on the CPU.
    old = [torch.zeros(len(r)) for r in RESPONSES]
    ref = [torch.zeros(len(r)) for r in RESPONSES]
    with pytest.raises(ReachedOnDevice):
        meta_learner.grpo_update(
            GRPOBatch("train", IDS, RESPONSES), old, ref, torch.tensor([1.0, -0.5, 0.25])
        )


def test_hf_engine_generates_on_its_model_device(world, monkeypatch):
    cfg, splits, model = world
    worker = RolloutWorker(cfg, model, splits)
    engine_model = worker.engine.model.to(META)

    def forward(**kwargs):  # the shared prefill, the engine's first call of the model
        _on_meta([v for v in kwargs.values() if isinstance(v, torch.Tensor)])
        raise ReachedOnDevice("prefill")

    monkeypatch.setattr(engine_model, "forward", forward)
    with pytest.raises(ReachedOnDevice):
        worker.generate("train", IDS[:2], 2, SamplingParams(max_new_tokens=4, seed=0))
