"""Rollouts with HF ``generate``: the CPU engine of local mode and of the tests."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from transformers import PreTrainedModel

from r2dist.models.batching import generation_inputs
from r2dist.models.processor import EncodedPrompt, VisionTextProcessor
from r2dist.rollout.base import Generation, SamplingParams


class HFRolloutEngine:
    """Generates in chunks of at most ``max_batch`` rows, G copies per prompt."""

    def __init__(self, model: PreTrainedModel, processor: VisionTextProcessor, max_batch: int = 64):
        self.model = model.eval()
        self.processor = processor
        self.max_batch = max_batch

    @torch.no_grad()
    def generate(
        self, prompts: Sequence[EncodedPrompt], n: int, params: SamplingParams
    ) -> list[list[Generation]]:
        rows = [p for p in prompts for _ in range(n)]
        # Seeded per call so that a resumed run samples what the uninterrupted one did.
        generator_state = torch.random.get_rng_state()
        torch.manual_seed(params.seed)
        try:
            flat: list[Generation] = []
            for start in range(0, len(rows), self.max_batch):
                flat.extend(self._generate_chunk(rows[start : start + self.max_batch], params))
        finally:
            torch.random.set_rng_state(generator_state)
        return [flat[i * n : (i + 1) * n] for i in range(len(prompts))]

    def _generate_chunk(
        self, rows: Sequence[EncodedPrompt], params: SamplingParams
    ) -> list[Generation]:
        proc = self.processor
        inputs = generation_inputs(rows, proc.pad_token_id).to(self.model.device)
        sampling = (
            {"do_sample": False}
            if params.greedy
            else {
                "do_sample": True,
                "temperature": params.temperature,
                "top_p": params.top_p,
                "top_k": 0,
            }
        )
        out = self.model.generate(
            **inputs.as_kwargs(),
            max_new_tokens=params.max_new_tokens,
            eos_token_id=proc.eos_token_id,
            pad_token_id=proc.pad_token_id,
            suppress_tokens=proc.banned_token_ids,
            **sampling,
        )
        new_tokens = out[:, inputs.input_ids.shape[1] :].tolist()
        return [self._to_generation(ids) for ids in new_tokens]

    def _to_generation(self, ids: list[int]) -> Generation:
        eos = self.processor.eos_token_id
        finished = eos in ids
        if finished:
            ids = ids[: ids.index(eos) + 1]
        return Generation(ids, self.processor.decode(ids), finished)

    def load_weights(self, weights: Mapping[str, torch.Tensor]) -> None:
        missing, unexpected = self.model.load_state_dict(dict(weights), strict=False)
        # Tied embeddings may be absent from the sender's dict; anything else is a bug.
        missing = [k for k in missing if not k.endswith("lm_head.weight")]
        if missing or unexpected:
            raise RuntimeError(
                f"weight sync mismatch: missing {missing[:5]}, unexpected {unexpected[:5]}"
            )
