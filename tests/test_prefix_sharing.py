"""Prefix sharing in the HF engine: each prompt is prefilled once and its cache expanded
to its G samples, and the engine samples exactly what HF ``generate`` over G copies of
every prompt (the engine before sharing) samples for the same seed: greedy, and at
temperature 1 with nucleus sampling too (the draws consume the generator alike)."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from ray_fixtures import build_world, tiny_config

from r2dist.models.batching import generation_inputs
from r2dist.models.processor import EncodedPrompt
from r2dist.rollout.base import SamplingParams
from r2dist.rollout.hf_engine import _sampling
from r2dist.workers.rollout_worker import RolloutWorker

IDS = ["s0", "s1", "s2"]
G = 4


@pytest.fixture(scope="module")
def worker(tmp_path_factory):
    root = tmp_path_factory.mktemp("prefix")
    splits, model = build_world(root, n=3)
    return RolloutWorker(tiny_config(root), model, splits)


def uneven_prompts(worker: RolloutWorker) -> list[EncodedPrompt]:
    """The prompts with a few text tokens cut from the second: prompts of different
    lengths, so that left padding and its positions are exercised."""
    prompts = worker.store.encode("train", IDS)
    short = prompts[1]
    assert not any(short.mm_token_type_ids[30:36])  # text tokens, after the image
    prompts[1] = dataclasses.replace(
        short,
        input_ids=short.input_ids[:30] + short.input_ids[36:],
        mm_token_type_ids=short.mm_token_type_ids[:30] + short.mm_token_type_ids[36:],
    )
    return prompts


def generate_over_copies(
    worker: RolloutWorker, prompts: list[EncodedPrompt], params: SamplingParams
) -> list[list[int]]:
    """The engine before prefix sharing: HF generate over G copies of each prompt, every
    row prefilled on its own, seeded as the engine seeds; rows cut after their stop token."""
    engine, proc = worker.engine, worker.engine.processor
    rows = [p for p in prompts for _ in range(G)]
    inputs = generation_inputs(rows, proc.pad_token_id)
    torch.manual_seed(params.seed)
    out = engine.model.generate(
        **inputs.as_kwargs(), max_new_tokens=params.max_new_tokens, eos_token_id=engine.stop_ids,
        pad_token_id=proc.pad_token_id, suppress_tokens=proc.banned_token_ids,
        repetition_penalty=1.0, **_sampling(params),
    )  # fmt: skip
    cut = []
    for ids in out[:, inputs.input_ids.shape[1] :].tolist():
        end = next((i for i, t in enumerate(ids) if t in engine.stop_ids), len(ids) - 1)
        cut.append(ids[: end + 1])
    return cut


@pytest.mark.parametrize(
    "params",
    [
        SamplingParams(max_new_tokens=12, greedy=True),
        SamplingParams(temperature=1.0, max_new_tokens=12, seed=3),
        SamplingParams(temperature=0.6, top_p=0.9, max_new_tokens=12, seed=7),
    ],
)
def test_shared_prefill_samples_what_generate_over_copies_samples(worker, params):
    prompts = uneven_prompts(worker)
    shared = [g.token_ids for group in worker.engine.generate(prompts, G, params) for g in group]
    want = generate_over_copies(worker, prompts, params)
    assert shared == want
    if not params.greedy:  # the seeded draw varies: samples of one prompt differ
        assert len({tuple(t) for t in shared[:G]}) > 1


def test_each_prompt_goes_through_the_vision_tower_once(worker):
    seen: list[int] = []
    visual = worker.engine.model.model.visual
    hook = visual.register_forward_hook(lambda m, args, out: seen.append(args[0].shape[0]))
    try:
        worker.generate("train", IDS, G, SamplingParams(max_new_tokens=2, seed=0))
    finally:
        hook.remove()
    patches = sum(p.pixel_values.shape[0] for p in worker.store.encode("train", IDS))
    assert seen == [patches]  # one forward of the 3 images, not of 3 x G copies
