"""Typed batches for generation and for learner forwards.

Generation pads on the left (new tokens append on the right for every row);
learner forwards pad on the right. Shapes are written as in the docstrings.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

from r2dist.models.processor import EncodedPrompt


@dataclass
class GenerationInputs:
    """input_ids, attention_mask: [B, Lp] left-padded; pixel_values: [sum P, D]; image_grid_thw: [B, 3]."""

    input_ids: torch.Tensor
    attention_mask: torch.Tensor
    pixel_values: torch.Tensor
    image_grid_thw: torch.Tensor

    def as_kwargs(self) -> dict[str, torch.Tensor]:
        return dict(vars(self))

    def to(self, device: torch.device) -> GenerationInputs:
        """The same inputs on ``device`` (the engine's model's device)."""
        return GenerationInputs(**{k: v.to(device) for k, v in vars(self).items()})


@dataclass
class SequenceBatch:
    """Prompt + response rows for a learner forward.

    input_ids, attention_mask: [N, L] right-padded.
    target_mask: [N, L-1], true where target token input_ids[:, 1:] is a response token.
    pixel_values: [sum P, D]; image_grid_thw: [N, 3].
    """

    input_ids: torch.Tensor
    attention_mask: torch.Tensor
    target_mask: torch.Tensor
    pixel_values: torch.Tensor
    image_grid_thw: torch.Tensor

    @property
    def num_rows(self) -> int:
        return self.input_ids.shape[0]

    def to(self, device: torch.device) -> SequenceBatch:
        """The same batch on ``device``: a model never moves its inputs itself
        (DeepSpeed's ``forward`` does not either)."""
        return SequenceBatch(**{k: v.to(device) for k, v in vars(self).items()})

    def model_kwargs(self) -> dict[str, torch.Tensor]:
        return {
            "input_ids": self.input_ids,
            "attention_mask": self.attention_mask,
            "pixel_values": self.pixel_values,
            "image_grid_thw": self.image_grid_thw,
        }


def generation_inputs(prompts: Sequence[EncodedPrompt], pad_id: int) -> GenerationInputs:
    width = max(len(p.input_ids) for p in prompts)
    ids = torch.full((len(prompts), width), pad_id, dtype=torch.long)
    mask = torch.zeros((len(prompts), width), dtype=torch.long)
    for row, p in enumerate(prompts):
        ids[row, width - len(p.input_ids) :] = torch.tensor(p.input_ids)
        mask[row, width - len(p.input_ids) :] = 1
    return GenerationInputs(
        ids,
        mask,
        torch.cat([p.pixel_values for p in prompts]),
        torch.cat([p.image_grid_thw for p in prompts]),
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
    lengths = [len(p.input_ids) + len(r) for p, r in zip(prompts, responses, strict=True)]
    width = max(lengths)
    ids = torch.full((len(prompts), width), pad_id, dtype=torch.long)
    mask = torch.zeros((len(prompts), width), dtype=torch.long)
    target = torch.zeros((len(prompts), width - 1), dtype=torch.bool)
    for row, (p, r) in enumerate(zip(prompts, responses, strict=True)):
        n_prompt = len(p.input_ids)
        ids[row, : lengths[row]] = torch.tensor(list(p.input_ids) + list(r))
        mask[row, : lengths[row]] = 1
        target[row, n_prompt - 1 : lengths[row] - 1] = True
    batch = SequenceBatch(
        ids,
        mask,
        target,
        torch.cat([p.pixel_values for p in prompts]),
        torch.cat([p.image_grid_thw for p in prompts]),
    )
    return batch if device is None else batch.to(device)

