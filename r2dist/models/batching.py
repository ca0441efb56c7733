"""Typed batches for generation and for learner forwards.

Generation pads on the left (new tokens append on the right for every row);
learner forwards pad on the right. Shapes are written as in the docstrings.
Every batch carries its rows' M-RoPE ``position_ids`` [3, B, L]
(r2dist.models.positions): padding takes position 0, as transformers'
``get_rope_index`` gives it, and is masked.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

from r2dist.models.positions import following
from r2dist.models.processor import EncodedPrompt


@dataclass
class GenerationInputs:
    """input_ids, attention_mask: [B, Lp] left-padded; pixel_values: [sum P, D]; image_grid_thw: [B, 3];
    position_ids: [3, B, Lp]. ``generate`` given these positions places each new token
    at the previous one's + 1 in every section: the prompt's M-RoPE max + 1 on."""

    input_ids: torch.Tensor
    attention_mask: torch.Tensor
    pixel_values: torch.Tensor
    image_grid_thw: torch.Tensor
    position_ids: torch.Tensor

    def as_kwargs(self) -> dict[str, torch.Tensor]:
        return dict(vars(self))

    def to(self, device: torch.device) -> GenerationInputs:
        """The same inputs on ``device`` (the engine's model's device)."""
        return GenerationInputs(**{k: v.to(device) for k, v in vars(self).items()})


@dataclass
class SequenceBatch:
    """Prompt + response rows for a learner forward.

    input_ids, attention_mask: [N, L] right-padded; position_ids: [3, N, L], the
    response's tokens from the prompt's M-RoPE max + 1 on.
    pixel_values: [sum P, D]; image_grid_thw: [N, 3].
    Response layout [N, R], R the longest response: ``response_ids[i, j]`` is token j
    of row i's response, predicted by the logits at ``logit_positions[i, j]`` (the
    position before it); ``response_mask`` is false past a response's end, where the
    position repeats one of the row's own and the id is the pad.
    """

    input_ids: torch.Tensor
    attention_mask: torch.Tensor
    pixel_values: torch.Tensor
    image_grid_thw: torch.Tensor
    position_ids: torch.Tensor
    logit_positions: torch.Tensor
    response_ids: torch.Tensor
    response_mask: torch.Tensor

    @property
    def num_rows(self) -> int:
        return self.input_ids.shape[0]

    def to(self, device: torch.device) -> SequenceBatch:
        """The same batch on ``device``: a model never moves its inputs itself
        (DeepSpeed's ``forward`` does not either)."""
        return SequenceBatch(**{k: v.to(device) for k, v in vars(self).items()})

    @property
    def num_tokens(self) -> int:
        """Padded tokens of one forward (rows x longest row): what a token budget bounds."""
        return self.input_ids.numel()

    def model_kwargs(self) -> dict[str, torch.Tensor]:
        """The forward's inputs; ``logits_to_keep`` makes the model's own lm_head run at
        the response positions only (no logits for the prompt, the image or padding)."""
        return {
            "input_ids": self.input_ids,
            "attention_mask": self.attention_mask,
            "pixel_values": self.pixel_values,
            "image_grid_thw": self.image_grid_thw,
            "position_ids": self.position_ids,
            "logits_to_keep": self.logit_positions,
        }


def generation_inputs(prompts: Sequence[EncodedPrompt], pad_id: int) -> GenerationInputs:
    width = max(len(p.input_ids) for p in prompts)
    ids = torch.full((len(prompts), width), pad_id, dtype=torch.long)
    mask = torch.zeros((len(prompts), width), dtype=torch.long)
    positions = torch.zeros((3, len(prompts), width), dtype=torch.long)
    for row, p in enumerate(prompts):
        ids[row, width - len(p.input_ids) :] = torch.tensor(p.input_ids)
        mask[row, width - len(p.input_ids) :] = 1
        positions[:, row, width - len(p.input_ids) :] = p.positions
    return GenerationInputs(
        ids,
        mask,
        torch.cat([p.pixel_values for p in prompts]),
        torch.cat([p.image_grid_thw for p in prompts]),
        positions,
    )


def sequence_batch(
    prompts: Sequence[EncodedPrompt],
    responses: Sequence[Sequence[int]],
    pad_id: int,
    device: torch.device | None = None,
) -> SequenceBatch:
    """Concatenate each prompt with its response; only response tokens are targets.

    Built on the CPU, returned on ``device`` (default: left on the CPU).
    """
    if len(prompts) != len(responses):
        raise ValueError(f"{len(prompts)} prompts but {len(responses)} responses")
    n = len(prompts)
    lengths = [len(p.input_ids) + len(r) for p, r in zip(prompts, responses, strict=True)]
    width, longest = max(lengths), max(len(r) for r in responses)
    ids = torch.full((n, width), pad_id, dtype=torch.long)
    mask = torch.zeros((n, width), dtype=torch.long)
    rope = torch.zeros((3, n, width), dtype=torch.long)
    positions = torch.zeros((n, longest), dtype=torch.long)
    targets = torch.full((n, longest), pad_id, dtype=torch.long)
    target_mask = torch.zeros((n, longest), dtype=torch.bool)
    for row, (p, r) in enumerate(zip(prompts, responses, strict=True)):
        n_prompt, n_resp = len(p.input_ids), len(r)
        ids[row, : lengths[row]] = torch.tensor(list(p.input_ids) + list(r))
        mask[row, : lengths[row]] = 1
        prompt_positions = p.positions
        rope[:, row, : lengths[row]] = torch.cat([prompt_positions, following(prompt_positions, n_resp)], 1)
        # Token j of the response sits at n_prompt + j; the logits before it predict it.
        positions[row] = torch.arange(longest).clamp(max=max(n_resp - 1, 0)) + n_prompt - 1
        targets[row, :n_resp] = torch.tensor(list(r))
        target_mask[row, :n_resp] = True
    batch = SequenceBatch(
        ids,
        mask,
        torch.cat([p.pixel_values for p in prompts]),
        torch.cat([p.image_grid_thw for p in prompts]),
        rope,
        positions,
        targets,
        target_mask,
    )
    return batch if device is None else batch.to(device)
