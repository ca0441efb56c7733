"""What the vLLM engine sends and gets back, as pure functions (no vLLM import).

vLLM expands the image placeholder itself and runs its own image processor, so
it wants the *unexpanded* prompt and an image, not r2dist's ``EncodedPrompt``.
Rather than keep the raw image beside every cached prompt, the image is rebuilt
from the prompt's own patches: it is exactly the resized image the learner sees,
its sides are already multiples of the patch grid, so vLLM's processor keeps its
size and produces the same patches (no second, slightly different resampling).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from PIL import Image

from r2dist.models.processor import EncodedPrompt, VisionTextProcessor
from r2dist.rollout.base import Generation, SamplingParams

# vLLM's logit bias for tokens a policy must never emit (HF uses suppress_tokens).
BANNED_LOGIT_BIAS = -100.0


def collapse_image_pads(ids: Sequence[int], image_token_id: int) -> list[int]:
    """The prompt with its run of image pad tokens folded back into one placeholder."""
    out: list[int] = []
    runs = 0
    for i, tok in enumerate(ids):
        if tok == image_token_id:
            if i > 0 and ids[i - 1] == image_token_id:
                continue
            runs += 1
        out.append(tok)
    if runs != 1:
        raise ValueError(f"expected one run of image tokens in the prompt, found {runs}")
    return out


def image_from_patches(
    pixel_values: torch.Tensor, grid_thw: torch.Tensor, image_processor: Any
) -> Image.Image:
    """Undo the Qwen2-VL patchify + normalisation: the resized RGB image as uint8.

    pixel_values: [t*h*w, C*tp*ps*ps] in the processor's patch order
    (t, h/m, w/m, m, m, C, tp, ps, ps); grid_thw: [1, 3] = (t, h, w) in patches.
    """
    t, h, w = (int(v) for v in grid_thw.reshape(-1)[:3])
    ps = image_processor.patch_size
    m = image_processor.merge_size
    tp = image_processor.temporal_patch_size
    channels = pixel_values.shape[-1] // (tp * ps * ps)
    x = pixel_values.float().reshape(t, h // m, w // m, m, m, channels, tp, ps, ps)
    x = x.permute(0, 6, 5, 1, 3, 7, 2, 4, 8).reshape(t * tp, channels, h * ps, w * ps)[0]
    if image_processor.do_normalize:
        mean = torch.tensor(image_processor.image_mean, dtype=torch.float32).view(-1, 1, 1)
        std = torch.tensor(image_processor.image_std, dtype=torch.float32).view(-1, 1, 1)
        x = x * std + mean
    if image_processor.do_rescale:
        x = x / image_processor.rescale_factor
    pixels = x.round().clamp(0, 255).to(torch.uint8).permute(1, 2, 0).numpy()
    return Image.fromarray(np.ascontiguousarray(pixels), mode="RGB")


def vllm_prompt(
    prompt: EncodedPrompt, processor: VisionTextProcessor, response: Sequence[int] = ()
) -> dict[str, Any]:
    """A vLLM ``TokensPrompt`` dict; ``response`` tokens are appended (for scoring)."""
    ids = collapse_image_pads(prompt.input_ids, processor.image_token_id) + list(response)
    image = image_from_patches(
        prompt.pixel_values, prompt.image_grid_thw, processor.image_processor
    )
    return {"prompt_token_ids": ids, "multi_modal_data": {"image": image}}


def sampling_kwargs(
    params: SamplingParams, n: int, seed: int, processor: VisionTextProcessor
) -> dict[str, Any]:
    """Keyword arguments of ``vllm.SamplingParams`` matching the HF engine's sampling.

    ``logprobs=0`` returns the sampled token's log-probability only.
    """
    kwargs: dict[str, Any] = {
        "n": n,
        "max_tokens": params.max_new_tokens,
        "seed": seed,
        "logprobs": 0,
        "stop_token_ids": [processor.eos_token_id],
        "logit_bias": {t: BANNED_LOGIT_BIAS for t in processor.banned_token_ids},
    }
    if params.greedy:
        kwargs["temperature"] = 0.0
    else:
        kwargs.update(temperature=params.temperature, top_p=params.top_p)
    return kwargs


def stop_token_ids(
    processor: VisionTextProcessor, generation_eos: int | Sequence[int] | None
) -> list[int]:
    """Every token that ends a response on vLLM, ``<|im_end|>`` first.

    ``sampling_kwargs`` asks for ``<|im_end|>``; vLLM adds to every request the
    tokenizer's EOS and the ``eos_token_id`` of the model's generation config
    (``SamplingParams.update_from_generation_config``; Qwen2.5-VL-Instruct lists
    ``<|im_end|>`` and ``<|endoftext|>``). The HF engine stops at this same set.
    """
    extra = [generation_eos] if isinstance(generation_eos, int) else list(generation_eos or ())
    ids = {processor.tokenizer.eos_token_id, *extra} - {None, processor.eos_token_id}
    return [processor.eos_token_id, *sorted(ids)]


def prompt_seed(seed: int, prompt_index: int, n: int) -> int:
    """Per-prompt seed: vLLM seeds sample j of a request with seed + j, so steps of n."""
    return seed + prompt_index * n


def token_logprobs_of(positions: Sequence[Any] | None, ids: Sequence[int]) -> list[float] | None:
    """Log-probability of each chosen token from vLLM's per-position {token: Logprob} maps."""
    if positions is None:
        return None
    return [float(pos[tok].logprob) for pos, tok in zip(positions, ids, strict=True)]


def to_generations(
    completions: Sequence[Any], processor: VisionTextProcessor, version: int
) -> list[Generation]:
    """vLLM ``CompletionOutput``s of one request, in sample order, as r2dist generations
    sampled by weight ``version``.

    Texts are decoded by r2dist's processor so both engines return the same text
    for the same tokens; "stop" means the end token was emitted. The log-probs are
    the learner's quantity (``llm_kwargs`` sets ``logprobs_mode``).
    """
    out = []
    for c in sorted(completions, key=lambda c: c.index):
        ids = list(c.token_ids)
        out.append(
            Generation(
                ids,
                processor.decode(ids),
                c.finish_reason == "stop",
                token_logprobs_of(c.logprobs, ids),
                version,
            )
        )
    return out


def response_logprobs(prompt_logprobs: Sequence[Any], response: Sequence[int]) -> list[float]:
    """Teacher-forced log p of ``response`` from vLLM's prompt log-probs of prompt + response."""
    if not response:
        return []
    tail = list(prompt_logprobs)[-len(response) :]
    values = token_logprobs_of(tail, response)
    assert values is not None
    return values
