"""The learner's mixed precision (``learner.mixed_precision``).

``bfloat16``: the forwards run under torch.autocast in bfloat16 over float32 weights
(matmuls and attention in bfloat16; weights, gradients and AdamW stay float32), as
TRL's ``bf16=True`` does, except the LM head: it runs in float32, because bfloat16
logits are too coarse for what the loss reads. Their spacing near a logit of 16 is
0.125, so two digits' log-probs would differ by rounding alone. Log-probs are then
taken in float32 (``r2dist.algo.logprobs``).
"""

from __future__ import annotations

import contextlib
import types

import torch
from torch.nn import functional as F


def forward_precision(mixed_precision: str, device: torch.device) -> contextlib.AbstractContextManager:
    """The context every learner forward runs in. Backward runs each op in its forward's dtype."""
    if mixed_precision == "bfloat16":
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()


def _float32_linear(head: torch.nn.Linear, hidden: torch.Tensor) -> torch.Tensor:
    with torch.autocast(hidden.device.type, enabled=False):
        return F.linear(hidden.float(), head.weight.float(), None if head.bias is None else head.bias.float())


def keep_head_float32(model: torch.nn.Module) -> None:
    """Make ``model``'s output embedding compute in float32 under autocast too.

    The head's ``forward`` is replaced on that module only, so parameters, tied weights and
    the state dict are untouched.
    """
    head = model.get_output_embeddings()
    head.forward = types.MethodType(_float32_linear, head)
