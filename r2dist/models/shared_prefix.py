"""Learner forwards that run each prompt once for all of its responses (GRPO groups).

A GRPO step holds G responses to every prompt. The plain forward
(``SequenceBatch``) runs prompt + response for each of the G rows, so the image
and the prompt text go through the model G times; at the local size the prompt
is about 95 of a row's 160 tokens. Here the prompts run once (left-padded, the
vision tower once per image) with ``use_cache``, their key/value cache is
gathered out to the rows that answer them, and the responses run on top of it.
Gradients flow back through the gathered cache to the one prompt forward, so
the loss, its gradient and every log-prob equal the plain forward's up to float
rounding (tests/test_shared_prefix.py).

Positions: M-RoPE, as in the plain forward (r2dist.models.positions). The
prompts run with their own positions (left-padded); response token j of a row
sits at its prompt's largest position + 1 + j in every section (the prompt's
length + its rope delta + j), whichever prompt of the batch it answers.

Needs the model's cache: not with gradient checkpointing (HF turns the cache off
when it recomputes layers), which ``validate`` refuses.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

from r2dist.models.batching import generation_inputs
from r2dist.models.processor import EncodedPrompt


@dataclass
class SharedPrefixBatch:
    """K prompts and the N rows answering them.

    prompt_ids, prompt_mask: [K, W] left-padded; pixel_values: [sum P, D];
    image_grid_thw: [K, 3]; prompt_positions: [3, K, W], M-RoPE;
    response_start: [K], the position of a response's first token (the prompt's
    largest position + 1).
    row_prompt: [N], the prompt of each row. response_ids, response_mask: [N, R]
    right-padded (the pad past a response's end is masked), as ``SequenceBatch``'s.
    """

    prompt_ids: torch.Tensor
    prompt_mask: torch.Tensor
    pixel_values: torch.Tensor
    image_grid_thw: torch.Tensor
    prompt_positions: torch.Tensor
    response_start: torch.Tensor
    row_prompt: torch.Tensor
    response_ids: torch.Tensor
    response_mask: torch.Tensor

    @property
    def num_rows(self) -> int:
        return self.response_ids.shape[0]

    @property
    def num_tokens(self) -> int:
        """Tokens of one pass: the prompts once, then the rows' responses."""
        return self.prompt_ids.numel() + self.response_ids.numel()

    def to(self, device: torch.device) -> SharedPrefixBatch:
        return SharedPrefixBatch(**{k: v.to(device) for k, v in vars(self).items()})


def shared_prefix_batch(
    prompts: Sequence[EncodedPrompt],
    row_prompt: Sequence[int],
    responses: Sequence[Sequence[int]],
    pad_id: int,
) -> SharedPrefixBatch:
    """``prompts`` once each; row i answers ``prompts[row_prompt[i]]`` with ``responses[i]``."""
    if len(row_prompt) != len(responses):
        raise ValueError(f"{len(row_prompt)} rows but {len(responses)} responses")
    if any(len(r) == 0 for r in responses):
        raise ValueError("a response has no tokens")
    inputs = generation_inputs(prompts, pad_id)
    longest = max(len(r) for r in responses)
    ids = torch.full((len(responses), longest), pad_id, dtype=torch.long)
    mask = torch.zeros((len(responses), longest), dtype=torch.bool)
    for row, r in enumerate(responses):
        ids[row, : len(r)] = torch.tensor(list(r))
        mask[row, : len(r)] = True
    return SharedPrefixBatch(
        inputs.input_ids,
        inputs.attention_mask,
        inputs.pixel_values,
        inputs.image_grid_thw,
        inputs.position_ids,
        torch.tensor([int(p.positions.max()) + 1 for p in prompts]),
        torch.tensor(list(row_prompt), dtype=torch.long),
        ids,
        mask,
    )


def shared_prefix_logits(model: torch.nn.Module, batch: SharedPrefixBatch) -> torch.Tensor:
    """[N, R, V]: the logits that predict ``batch.response_ids[i, j]``, as the plain
    forward's at the position before that token.

    ``model`` is the HF model or an engine that forwards its keywords to it.
    """
    mask = batch.prompt_mask
    prompt_out = model(
        input_ids=batch.prompt_ids,
        attention_mask=mask,
        pixel_values=batch.pixel_values,
        image_grid_thw=batch.image_grid_thw,
        position_ids=batch.prompt_positions,
        use_cache=True,
        logits_to_keep=1,
    )
    cache = prompt_out.past_key_values
    cache.batch_select_indices(batch.row_prompt)  # each row gets its prompt's keys and values
    rows = batch.row_prompt
    start = batch.response_start[rows]
    steps = torch.arange(batch.response_ids.shape[1], device=start.device)
    response_out = model(
        input_ids=batch.response_ids,
        attention_mask=torch.cat([mask[rows], batch.response_mask.to(mask.dtype)], dim=1),
        position_ids=(start[:, None] + steps[None]).expand(3, -1, -1),
        past_key_values=cache,
        use_cache=True,
    )
    # Token 0 of a response is predicted at its prompt's last position; token j > 0
    # at response position j - 1.
    first = prompt_out.logits[rows]
    return torch.cat([first, response_out.logits[:, :-1]], dim=1)
