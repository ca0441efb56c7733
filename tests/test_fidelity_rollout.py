"""The HF engine samples what the learner models and vLLM runs: it stops at vLLM's
stop tokens and ignores a checkpoint's repetition penalty, as vLLM does."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import pytest
import torch
from ray_fixtures import build_world, tiny_config

from r2dist.models.loading import load_processor
from r2dist.rollout.base import SamplingParams
from r2dist.rollout.vllm_inputs import stop_token_ids
from r2dist.workers.learner import GRPOBatch, Learner
from r2dist.workers.rollout_worker import RolloutWorker

IDS = ["s0", "s1"]


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("rollout")
    splits, model = build_world(root, n=2)
    return tiny_config(root, learner={"backend": "torch"}), splits, model


def with_generation_config(model: Path, out: Path, **fields) -> Path:
    """A copy of ``model`` whose generation_config.json also sets ``fields`` (as a Hub
    checkpoint's does)."""
    shutil.copytree(model, out)
    path = out / "generation_config.json"
    path.write_text(json.dumps({**json.loads(path.read_text()), **fields}))
    return out


def tokens(worker: RolloutWorker, params: SamplingParams) -> list[list[int]]:
    return [g.token_ids for group in worker.generate("train", IDS, 2, params) for g in group]


def test_stop_set_is_what_vllm_adds(world):
    cfg, _, model = world
    processor = load_processor(model, cfg.model)
    im_end = processor.eos_token_id
    assert stop_token_ids(processor, im_end) == [im_end]
    # Qwen2.5-VL-Instruct's generation config: [<|im_end|>, <|endoftext|>].
    assert stop_token_ids(processor, [im_end, 7]) == [im_end, 7]
    assert stop_token_ids(processor, None) == [im_end]


def test_hf_engine_stops_at_the_generation_configs_eos(world, tmp_path):
    cfg, splits, model = world
    greedy = SamplingParams(max_new_tokens=8, greedy=True)
    plain = tokens(RolloutWorker(cfg, model, splits), greedy)
    first = plain[0][0]
    assert len(plain[0]) == 8 and first != load_processor(model, cfg.model).eos_token_id
    # vLLM would stop at this token too (the generation config's eos_token_id).
    im_end = json.loads((model / "generation_config.json").read_text())["eos_token_id"]
    stops = with_generation_config(model, tmp_path / "m", eos_token_id=[im_end, first])
    worker = RolloutWorker(cfg, stops, splits)
    generation = worker.generate("train", IDS[:1], 1, greedy)[0][0]
    assert generation.token_ids == [first] and generation.finished


def sharpened(worker: RolloutWorker) -> RolloutWorker:
    """The random model's logits are near zero, so a penalty would barely move its
    distribution: scale them up (the final norm feeds the tied lm_head)."""
    with torch.no_grad():
        worker.engine.model.model.language_model.norm.weight.mul_(50.0)
    return worker


def test_hf_engine_ignores_a_checkpoints_repetition_penalty(world, tmp_path):
    cfg, splits, model = world
    params = SamplingParams(temperature=1.0, max_new_tokens=16, seed=3)
    # Qwen2.5-VL-Instruct's generation config: 1.05, which HF generate would apply.
    penalised = with_generation_config(model, tmp_path / "m", repetition_penalty=1.05)
    plain = tokens(sharpened(RolloutWorker(cfg, model, splits)), params)
    assert tokens(sharpened(RolloutWorker(cfg, penalised, splits)), params) == plain


def test_behaviour_logprobs_are_the_learners_at_the_sampling_temperature(world):
    """What an asynchronous learner divides by: each sampled token's log p under
    softmax(logits / T), as the learner computes it teacher-forced, and the version.
    (The sharpened model puts no mass on the suppressed vision tokens, the one
    difference: the sampler renormalises without them, the learner does not.)"""
    cfg, splits, model = world
    cfg = dataclasses.replace(cfg, rollout=dataclasses.replace(cfg.rollout, temperature=0.7))
    worker = sharpened(RolloutWorker(cfg, model, splits))
    worker.engine.weight_version = 4
    params = SamplingParams(temperature=0.7, max_new_tokens=8, seed=5)
    groups = worker.generate("train", IDS, 2, params)
    flat = [g for group in groups for g in group]
    assert all(g.version == 4 and len(g.logprobs) == len(g.token_ids) for g in flat)
    learner = Learner(cfg, "grpo", model, splits)
    learner.engine.model.load_state_dict(worker.engine.model.state_dict())
    row_ids = [i for i in IDS for _ in range(2)]
    teacher = learner.logprobs(GRPOBatch("train", row_ids, [g.token_ids for g in flat]))
    for g, expected in zip(flat, teacher, strict=True):
        torch.testing.assert_close(torch.tensor(g.logprobs), expected, atol=1e-4, rtol=1e-4)
