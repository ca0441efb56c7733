"""Log-probabilities and entropy from logits, without extra [N, L, V] copies.

Both work in float32: bfloat16 log-probs are too coarse for a PPO ratio. For
float32 logits nothing of size [N, L, V] is kept besides the logits
themselves; bfloat16 logits cost one float32 copy.
"""

from __future__ import annotations

import torch
from torch import Tensor


def token_logprobs(logits: Tensor, targets: Tensor) -> Tensor:
    """log p(targets) [N, L] from logits [N, L, V]; targets must be valid ids (mask later).

    logsumexp + gather instead of log_softmax: autograd keeps only the logits
    and an [N, L] result, and recomputes the softmax in backward.
    """
    if logits.shape[:-1] != targets.shape:
        raise ValueError(f"logits {tuple(logits.shape)} and targets {tuple(targets.shape)} differ")
    logits = logits.float()
    picked = logits.gather(-1, targets.long().unsqueeze(-1)).squeeze(-1)
    return picked - torch.logsumexp(logits, dim=-1)


def entropy_from_logits(logits: Tensor) -> Tensor:
    """Entropy [N, L] of the softmax over the last dim: H = logsumexp(z) - sum_v p_v z_v."""
    logits = logits.float()
    probs = torch.softmax(logits, dim=-1)
    # einsum contracts as a batched dot product: no [N, L, V] product tensor.
    return torch.logsumexp(logits, dim=-1) - torch.einsum("...v,...v->...", probs, logits)
