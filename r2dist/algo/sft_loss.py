"""Stage-1 next-token cross-entropy on the assistant response (docs/method.md §2)."""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor

IGNORE_INDEX = -100


def _shift_labels(labels: Tensor) -> Tensor:
    # Shift the labels, not the logits: slicing logits[:, :-1] would force a copy.
    return F.pad(labels[:, 1:], (0, 1), value=IGNORE_INDEX)


def sft_num_tokens(labels: Tensor) -> int:
    """Tokens that carry loss in ``labels`` [N, L] (after the shift); sum over micro-batches."""
    return int((labels[:, 1:] != IGNORE_INDEX).sum())


def sft_loss(logits: Tensor, labels: Tensor, global_num_tokens: int | None = None) -> Tensor:
    """Mean cross-entropy of logits [N, L, V] at position t against labels[:, t+1].

    ``labels`` uses -100 for prompt, image and padding tokens. Under gradient
    accumulation pass the whole batch's ``sft_num_tokens`` as
    ``global_num_tokens`` so the micro-batch losses sum to the full-batch loss.
    """
    if labels.dim() != 2 or logits.shape[:-1] != labels.shape:
        raise ValueError(f"logits {tuple(logits.shape)} and labels {tuple(labels.shape)} differ")
    target = _shift_labels(labels)
    total = F.cross_entropy(
        logits.flatten(0, -2).float(),
        target.flatten(),
        ignore_index=IGNORE_INDEX,
        reduction="sum",
    )
    if global_num_tokens is not None:
        return total / max(global_num_tokens, 1)
    return total / (target != IGNORE_INDEX).sum().clamp(min=1)
