"""M-RoPE positions of image tokens in every HF forward (r2dist.models.positions).

Qwen2.5-VL and vLLM place an image's tokens on its (t, h, w) grid and resume the
text at the image's start + max(h, w). r2dist's batches (left-padded for
generation, right-padded for the learner, shared prefixes) must give every row
the positions transformers' own ``get_rope_index`` gives that row alone; the
learner's log-probs and the HF engine's generations must equal HF's forward and
``generate`` given ``mm_token_type_ids`` on each prompt alone.
"""

from __future__ import annotations

import dataclasses

import pytest
import torch
from ray_fixtures import build_world, tiny_config
from test_prefix_sharing import uneven_prompts

from r2dist.models.batching import generation_inputs, sequence_batch
from r2dist.models.loading import load_model, load_processor
from r2dist.models.positions import mrope_positions
from r2dist.models.shared_prefix import shared_prefix_batch
from r2dist.rollout.base import SamplingParams
from r2dist.workers.learner import GRPOBatch, Learner, LearnerSpec
from r2dist.workers.rollout_worker import RolloutWorker

IDS = ["s0", "s1", "s2"]
RESPONSES = [[120, 130, 7], [140, 150, 160, 170, 180, 7], [190]]


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("mrope")
    splits, random_dir = build_world(root, n=3)
    cfg = tiny_config(root)
    model_dir = sharpened(random_dir, cfg, root / "sharp")
    worker = RolloutWorker(cfg, model_dir, splits)
    return cfg, model_dir, splits, worker, uneven_prompts(worker)


def sharpened(model_dir, cfg, out):
    """The tiny model with 8x query and key weights: a random model's attention is
    nearly uniform, so positions barely move its log-probs; sharp attention makes
    a wrong position show well above float rounding."""
    model = load_model(model_dir, cfg.model)
    with torch.no_grad():
        for layer in model.model.language_model.layers:
            layer.self_attn.q_proj.weight.mul_(8)
            layer.self_attn.k_proj.weight.mul_(8)
    model.save_pretrained(str(out))
    load_processor(model_dir, cfg.model).save_pretrained(out)
    return out


def rope_index(model, ids: list[int], types: list[int], grid: torch.Tensor) -> torch.Tensor:
    """[3, L]: transformers' own M-RoPE positions of one unpadded row."""
    positions, _ = model.model.get_rope_index(
        torch.tensor([ids]), mm_token_type_ids=torch.tensor([types]), image_grid_thw=grid
    )
    return positions[:, 0]


def hf_response_logprobs(model, prompt, response: list[int], temperature: float) -> torch.Tensor:
    """log p of ``response`` after ``prompt`` from HF's forward of the row alone, given
    ``mm_token_type_ids`` (HF derives the M-RoPE positions itself)."""
    ids = torch.tensor([prompt.input_ids + response])
    types = torch.tensor([prompt.mm_token_type_ids + [0] * len(response)])
    with torch.no_grad():
        logits = model(
            input_ids=ids, pixel_values=prompt.pixel_values, image_grid_thw=prompt.image_grid_thw,
            mm_token_type_ids=types,
        ).logits[0]  # fmt: skip
    start = len(prompt.input_ids) - 1
    logp = (logits[start : start + len(response)].double() / temperature).log_softmax(-1)
    return logp.gather(-1, torch.tensor(response)[:, None]).squeeze(-1).float()


def test_positions_of_a_non_square_image_equal_get_rope_index(world):
    cfg, model_dir, *_ = world
    model = load_model(model_dir, cfg.model)
    grid = torch.tensor([[1, 4, 8]])  # 2 x 4 tokens after the 2 x 2 merge: text resumes at +4
    types = [0] * 3 + [1] * 8 + [0] * 5
    got = mrope_positions(types, grid, model.config.vision_config.spatial_merge_size)
    assert torch.equal(got, rope_index(model, list(range(len(types))), types, grid))
    assert int(got.max()) + 1 - len(types) == -4  # the rope delta


def test_batch_positions_equal_get_rope_index_per_row(world):
    cfg, model_dir, _, worker, prompts = world
    model = worker.engine.model
    lengths = [len(p.input_ids) for p in prompts]
    assert len(set(lengths)) > 1 and all(any(p.mm_token_type_ids) for p in prompts)
    pad = worker.store.processor.pad_token_id
    inputs = generation_inputs(prompts, pad)  # left-padded
    width = inputs.input_ids.shape[1]
    for row, p in enumerate(prompts):
        want = rope_index(model, p.input_ids, p.mm_token_type_ids, p.image_grid_thw)
        assert not torch.equal(want[0], torch.arange(len(p.input_ids)))  # not 1-D
        assert torch.equal(inputs.position_ids[:, row, width - len(p.input_ids) :], want)
    batch = sequence_batch(prompts, RESPONSES, pad)  # right-padded prompt + response
    for row, (p, r) in enumerate(zip(prompts, RESPONSES, strict=True)):
        n = len(p.input_ids) + len(r)
        want = rope_index(model, p.input_ids + r, p.mm_token_type_ids + [0] * len(r), p.image_grid_thw)
        assert torch.equal(batch.position_ids[:, row, :n], want)
    shared = shared_prefix_batch(prompts, [0, 1, 2], RESPONSES, pad)
    assert torch.equal(shared.prompt_positions, inputs.position_ids)
    starts = [int(batch.position_ids[0, row, len(p.input_ids)]) for row, p in enumerate(prompts)]
    assert shared.response_start.tolist() == starts


@pytest.mark.parametrize("sharing", [False, True])
def test_learner_logprobs_equal_hf_forward_with_mm_token_type_ids(world, sharing):
    cfg, model_dir, splits, _, _ = world
    cfg = dataclasses.replace(
        cfg,
        learner=dataclasses.replace(cfg.learner, backend="torch", prefix_sharing=sharing),
        rollout=dataclasses.replace(cfg.rollout, temperature=0.7),
        grpo=dataclasses.replace(cfg.grpo, micro_batch_size=4),
    )
    learner = Learner(cfg, LearnerSpec("grpo", model_dir, splits, ref_path=model_dir))
    ids = ["s0", "s0", "s1", "s1"]  # groups of two: one shared prompt forward each
    responses = [[120, 130, 7], [140], [150, 160, 170, 7], [180, 7]]
    prompts = learner.store.encode("train", ids)
    want = [hf_response_logprobs(learner.engine.model, p, r, 0.7) for p, r in zip(prompts, responses, strict=True)]
    batch = GRPOBatch("train", ids, responses)
    for got, w in zip(learner.logprobs(batch), want, strict=True):
        torch.testing.assert_close(got, w, rtol=0, atol=2e-5)
    for got, w in zip(learner.logprobs(batch, reference=True), want, strict=True):
        torch.testing.assert_close(got, w, rtol=0, atol=2e-5)


def test_sft_loss_is_the_cross_entropy_under_mrope_positions(world):
    cfg, model_dir, splits, _, _ = world
    cfg = dataclasses.replace(cfg, learner=dataclasses.replace(cfg.learner, backend="torch"))
    learner = Learner(cfg, LearnerSpec("sft", model_dir, splits))
    samples = learner.store.samples("train", IDS)
    proc = learner.store.processor
    responses = [proc.encode_response(learner.store.sft_target(s)) for s in samples]
    prompts = learner.store.encode("train", IDS)
    logp = [hf_response_logprobs(learner.engine.model, p, r, 1.0) for p, r in zip(prompts, responses, strict=True)]
    want = -float(torch.cat(logp).sum()) / sum(len(r) for r in responses)
    # 1-D positions move the mean by 5e-5 here, float rounding by 3e-8.
    assert learner.sft_step("train", IDS).loss == pytest.approx(want, rel=0, abs=1e-6)


def test_engine_generates_what_hf_generate_with_mm_token_type_ids_generates(world):
    _, _, _, worker, prompts = world
    engine, proc = worker.engine, worker.engine.processor
    params = SamplingParams(max_new_tokens=10, greedy=True)
    groups = engine.generate(prompts, 2, params)
    for p, group in zip(prompts, groups, strict=True):
        out = engine.model.generate(
            input_ids=torch.tensor([p.input_ids]), pixel_values=p.pixel_values,
            image_grid_thw=p.image_grid_thw, mm_token_type_ids=torch.tensor([p.mm_token_type_ids]),
            max_new_tokens=params.max_new_tokens, do_sample=False, eos_token_id=engine.stop_ids,
            pad_token_id=proc.pad_token_id, suppress_tokens=proc.banned_token_ids, repetition_penalty=1.0,
            output_logits=True, return_dict_in_generate=True,
        )  # fmt: skip
        tokens = out.sequences[0, len(p.input_ids) :]
        # The behaviour log-probs are the learner's: the raw logits over the whole vocabulary.
        logps = torch.stack([z[0].float().log_softmax(-1) for z in out.logits]).gather(-1, tokens[:, None]).squeeze(-1)
        for g in group:  # both greedy samples, from one shared prefill
            n = len(g.token_ids)
            assert g.token_ids == tokens[:n].tolist()
            torch.testing.assert_close(torch.tensor(g.logprobs), logps[:n], rtol=0, atol=1e-5)
