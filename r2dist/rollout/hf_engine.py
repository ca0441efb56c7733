"""Rollouts with HF ``generate``: the CPU engine of local mode and of the tests."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import torch
from transformers import Cache, PreTrainedModel, StaticCache

from r2dist.models.batching import GenerationInputs, generation_inputs
from r2dist.models.processor import EncodedPrompt, VisionTextProcessor
from r2dist.rollout.base import Generation, SamplingParams
from r2dist.rollout.vllm_inputs import stop_token_ids
from r2dist.sync.buckets import check_version
from r2dist.sync.receivers import Receiver, receiver_for


class HFRolloutEngine:
    """Generates in chunks of at most ``max_batch`` rows, G samples per prompt from one
    prefill of it (its KV cache repeated G times): the same draws as G copies.

    The sampler is the one the learner models and vLLM runs: tokens drawn from
    softmax(logits / temperature) (the learner's log-probs, KL and entropy use the
    same temperature), ``top_k=0`` to turn off HF's default top-50, and
    ``repetition_penalty=1`` over whatever a checkpoint's generation config says
    (Qwen2.5-VL-Instruct ships 1.05; vLLM ignores it when given SamplingParams).
    Responses end at the stop tokens vLLM uses (``stop_token_ids``).

    Not modelled by the learner, as in TRL and verl: ``top_p < 1`` truncation (the
    learner normalises over the whole vocabulary, so with top_p < 1 the ratio and
    the KL are those of the untruncated distribution) and the suppressed vision
    tokens (mass the model puts on them stays in the learner's normaliser). The
    behaviour log-probs each generation carries are therefore the learner's quantity
    too: log softmax(logits / T) over the whole vocabulary, from the raw logits.
    """

    def __init__(
        self,
        model: PreTrainedModel,
        processor: VisionTextProcessor,
        max_batch: int = 64,
        device_key: int = 0,
        sleep_when_idle: bool = False,
    ):
        self.model = model.eval()
        self.sleep_when_idle = sleep_when_idle
        self.asleep = False
        self.processor = processor
        self.max_batch = max_batch
        self.device_key = device_key  # placement bundle: picks this engine's shm handle
        self.stop_ids = stop_token_ids(processor, model.generation_config.eos_token_id)
        self.weight_version = 0
        self._names = set(self.model.state_dict())
        self._receiver: Receiver | None = None
        self._pending: int | None = None
        self._loaded: set[str] = set()

    @torch.no_grad()
    def generate(
        self, prompts: Sequence[EncodedPrompt], n: int, params: SamplingParams
    ) -> list[list[Generation]]:
        if self.asleep:
            raise RuntimeError(
                "generate on a sleeping engine: sleep level 2 discarded its weights; "
                "sync new ones first (as vLLM after LLM.sleep(level=2))"
            )
        # Seeded per call so that a resumed run samples what the uninterrupted one did.
        generator_state = torch.random.get_rng_state()
        torch.manual_seed(params.seed)
        per_chunk = max(1, self.max_batch // n)  # prompts whose n samples fit max_batch rows
        try:
            flat: list[Generation] = []
            for start in range(0, len(prompts), per_chunk):
                flat.extend(self._generate_chunk(prompts[start : start + per_chunk], n, params))
        finally:
            torch.random.set_rng_state(generator_state)
        return [flat[i * n : (i + 1) * n] for i in range(len(prompts))]

    def _generate_chunk(
        self, prompts: Sequence[EncodedPrompt], n: int, params: SamplingParams
    ) -> list[Generation]:
        """n samples of each prompt, rows prompt-major, from one prefill per prompt."""
        proc = self.processor
        inputs = generation_inputs(prompts, proc.pad_token_id).to(self.model.device)
        out = self.model.generate(
            input_ids=inputs.input_ids.repeat_interleave(n, dim=0),
            attention_mask=inputs.attention_mask.repeat_interleave(n, dim=0),
            position_ids=inputs.position_ids.repeat_interleave(n, dim=1),
            past_key_values=self._shared_prefill(inputs, n, params.max_new_tokens),
            max_new_tokens=params.max_new_tokens,
            eos_token_id=self.stop_ids,
            pad_token_id=proc.pad_token_id,
            suppress_tokens=proc.banned_token_ids,
            repetition_penalty=1.0,
            output_logits=True,
            return_dict_in_generate=True,
            **_sampling(params),
        )
        new_tokens = out.sequences[:, inputs.input_ids.shape[1] :]
        temperature = 1.0 if params.greedy else params.temperature
        logprobs = _sampled_logprobs(out.logits, new_tokens, temperature)
        return [
            self._to_generation(ids, lps)
            for ids, lps in zip(new_tokens.tolist(), logprobs.tolist(), strict=True)
        ]

    def _shared_prefill(self, inputs: GenerationInputs, n: int, max_new_tokens: int) -> Cache:
        """The KV cache of every prompt token but the last, computed once per prompt (the
        image and the text through the model once) and repeated for its n samples,
        in a cache preallocated for the whole generation (HF's ``StaticCache``): each
        decoding step then writes its keys in place instead of concatenating every
        layer's cache anew (the dynamic cache's ``torch.cat`` was a tenth of a
        decode step at the local size).

        ``generate`` then runs the uncached last token as its first step, so it samples
        from the logits a prefill of n copies would give, drawing from the generator in
        the same order. Positions are the prompts' M-RoPE ones (``inputs.position_ids``):
        ``generate`` is given them too, so its first step runs the last prompt token at
        its own position and every decode step the previous position + 1, the
        positions vLLM gives them (``generate``'s own rope deltas are never used).
        """
        out = self.model(
            input_ids=inputs.input_ids[:, :-1],
            attention_mask=inputs.attention_mask[:, :-1],
            pixel_values=inputs.pixel_values,
            image_grid_thw=inputs.image_grid_thw,
            position_ids=inputs.position_ids[..., :-1],
            use_cache=True,
            logits_to_keep=1,
        )
        shared = out.past_key_values
        shared.batch_repeat_interleave(n)
        cache = StaticCache(self.model.config, max_cache_len=inputs.input_ids.shape[1] + max_new_tokens)
        for layer_idx, layer in enumerate(shared.layers):
            cache.update(layer.keys, layer.values, layer_idx)
        return cache

    def _to_generation(self, ids: list[int], logprobs: list[float]) -> Generation:
        """Cut after the first stop token (what follows it is padding)."""
        end = next((i for i, tok in enumerate(ids) if tok in self.stop_ids), None)
        if end is not None:
            ids, logprobs = ids[: end + 1], logprobs[: end + 1]
        text = self.processor.decode(ids)
        return Generation(ids, text, end is not None, logprobs, self.weight_version)

    # ----------------------------------------------------------------- sleep mode

    def shutdown(self) -> None:
        """Nothing outside this process to stop."""

    def sleep(self) -> None:
        """With ``rollout.sleep_when_idle``, vLLM's level 2 made honest on the CPU: every
        weight is overwritten with NaN and ``generate`` refuses until a sync has
        loaded all of them again, so a path that generates after a sleep without a
        sync fails here as it would sample garbage under vLLM."""
        if not self.sleep_when_idle or self.asleep:
            return
        with torch.no_grad():
            for param in self.model.parameters():
                param.fill_(float("nan"))
        self.asleep = True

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
        self.asleep = False  # every weight was loaded anew

    def _load(self, named: Iterable[tuple[str, torch.Tensor]]) -> None:
        named = dict(named)
        unexpected = sorted(set(named) - self._names)
        if unexpected:
            raise RuntimeError(f"weight sync mismatch: unexpected {unexpected[:5]}")
        with torch.no_grad():
            self.model.load_state_dict(named, strict=False)
        self._loaded |= set(named)


def _sampled_logprobs(
    logits: Sequence[torch.Tensor], tokens: torch.Tensor, temperature: float
) -> torch.Tensor:
    """[rows, steps] log p of each sampled token as the learner computes it: log
    softmax(raw logits / T) over the whole vocabulary (no top-p, no suppressed tokens)."""
    steps = torch.stack([(z.float() / temperature).log_softmax(-1) for z in logits], dim=1)
    return steps.gather(-1, tokens[:, : steps.shape[1], None]).squeeze(-1).cpu()


def _sampling(params: SamplingParams) -> dict[str, Any]:
    """``generate`` keywords of greedy decoding, or of sampling at T and top_p with no top-k."""
    if params.greedy:
        return {"do_sample": False}
    return {"do_sample": True, "temperature": params.temperature, "top_p": params.top_p, "top_k": 0}
