"""Rollouts with HF ``generate``: the CPU engine of local mode and of the tests."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import torch
from transformers import PreTrainedModel

from r2dist.models.batching import generation_inputs
from r2dist.models.processor import EncodedPrompt, VisionTextProcessor
from r2dist.rollout.base import Generation, SamplingParams
from r2dist.sync.buckets import check_version
from r2dist.sync.receivers import Receiver, receiver_for


class HFRolloutEngine:
    """Generates in chunks of at most ``max_batch`` rows, G copies per prompt."""

    def __init__(
        self,
        model: PreTrainedModel,
        processor: VisionTextProcessor,
        max_batch: int = 64,
        device_key: int = 0,
    ):
        self.model = model.eval()
        self.processor = processor
        self.max_batch = max_batch
        self.device_key = device_key  # placement bundle: picks this engine's shm handle
        self.weight_version = 0
        self._names = set(self.model.state_dict())
        self._receiver: Receiver | None = None
        self._pending: int | None = None
        self._loaded: set[str] = set()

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

    # ----------------------------------------------------------------- weight sync

    def load_weights(self, weights: Mapping[str, torch.Tensor], version: int) -> None:
        self.start_weight_update(version)
        self._load(weights.items())
        self.finish_weight_update(version)

    def init_weight_transfer_engine(self, init_info: dict[str, Any]) -> None:
        self._receiver = None  # leave the previous sender's group first
        self._receiver = receiver_for(init_info, self.device_key)

    def start_weight_update(self, version: int) -> None:
        check_version(version, self.weight_version)
        self._pending, self._loaded = version, set()

    def update_weights(self, update_info: dict[str, Any]) -> None:
        if self._receiver is None or self._pending is None:
            raise RuntimeError("update_weights outside a weight update (init, then start first)")
        self._load(self._receiver.receive(update_info, self._pending, self.weight_version))

    def finish_weight_update(self, version: int) -> None:
        if self._pending != version:
            raise RuntimeError(f"finish_weight_update({version}) for a sync of {self._pending}")
        # Tied embeddings may be absent from the sender's dict; anything else is a bug.
        missing = sorted(
            k for k in self._names - self._loaded if not k.endswith("lm_head.weight")
        )
        self._pending = None
        if missing:
            raise RuntimeError(f"weight sync {version} left parameters unloaded: {missing[:5]}")
        self.weight_version = version

    def _load(self, named: Iterable[tuple[str, torch.Tensor]]) -> None:
        named = dict(named)
        unexpected = sorted(set(named) - self._names)
        if unexpected:
            raise RuntimeError(f"weight sync mismatch: unexpected {unexpected[:5]}")
        with torch.no_grad():
            self.model.load_state_dict(named, strict=False)
        self._loaded |= set(named)
