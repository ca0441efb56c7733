"""Log-probabilities and entropy from logits at the sampling temperature.

Responses are sampled from softmax(z / T), so the policy gradient, the PPO
ratio and the KL must read log-probs of that same distribution (TRL and verl
divide the logits by the sampling temperature for the policy, old and
reference passes). Top-p truncation and suppressed tokens are not modelled,
as in TRL and verl (see ``r2dist.rollout.hf_engine``).

Both work in float32: bfloat16 log-probs are too coarse for a PPO ratio. At
T = 1 float32 logits are used as they are, so nothing of size [N, L, V] is
kept besides the logits themselves; bfloat16 logits, or any other
temperature, cost one float32 copy. The learner asks the model for logits at
response positions only and reads them in chunks (``chunked_logprobs``), so
that copy is one chunk's.
"""

from __future__ import annotations

import torch
from torch import Tensor
from torch.utils.checkpoint import checkpoint


def tempered(logits: Tensor, temperature: float = 1.0) -> Tensor:
    """float32 logits / T: the logits of the distribution responses are sampled from."""
    if not temperature > 0:
        raise ValueError(f"temperature must be > 0, got {temperature}")
    logits = logits.float()
    return logits if temperature == 1.0 else logits / temperature


def token_logprobs(logits: Tensor, targets: Tensor, temperature: float = 1.0) -> Tensor:
    """log softmax(logits / T)(targets) [N, L] from logits [N, L, V]; targets must be
    valid ids (mask later).

    logsumexp + gather instead of log_softmax: autograd keeps only the (tempered)
    logits and an [N, L] result, and recomputes the softmax in backward.
    """
    if logits.shape[:-1] != targets.shape:
        raise ValueError(f"logits {tuple(logits.shape)} and targets {tuple(targets.shape)} differ")
    z = tempered(logits, temperature)
    picked = z.gather(-1, targets.long().unsqueeze(-1)).squeeze(-1)
    return picked - torch.logsumexp(z, dim=-1)


def entropy_from_logits(logits: Tensor, temperature: float = 1.0) -> Tensor:
    """Entropy [N, L] of softmax(logits / T) over the last dim: H = logsumexp(z) - sum_v p_v z_v."""
    z = tempered(logits, temperature)
    probs = torch.softmax(z, dim=-1)
    # einsum contracts as a batched dot product: no [N, L, V] product tensor.
    return torch.logsumexp(z, dim=-1) - torch.einsum("...v,...v->...", probs, z)


def chunked_logprobs(
    logits: Tensor, targets: Tensor, temperature: float = 1.0, chunk: int = 2048
) -> Tensor:
    """``token_logprobs`` of logits [N, R, V], ``chunk`` positions at a time.

    Under autograd each chunk is checkpointed: the float32 (tempered) copy of one
    chunk exists at a time, in forward and again in backward, instead of one of the
    whole [N, R, V] kept for backward.
    """
    if logits.shape[:-1] != targets.shape:
        raise ValueError(f"logits {tuple(logits.shape)} and targets {tuple(targets.shape)} differ")
    flat_logits, flat_targets = logits.flatten(0, 1), targets.flatten()
    grad = torch.is_grad_enabled() and logits.requires_grad
    parts = []
    for start in range(0, flat_targets.numel(), chunk):
        piece = (flat_logits[start : start + chunk], flat_targets[start : start + chunk])
        if grad:
            parts.append(checkpoint(token_logprobs, *piece, temperature, use_reentrant=False))
        else:
            parts.append(token_logprobs(*piece, temperature))
    return torch.cat(parts).view(targets.shape) if parts else logits.new_zeros(targets.shape)


@torch.no_grad()
def chunked_entropy(logits: Tensor, temperature: float = 1.0, chunk: int = 2048) -> Tensor:
    """``entropy_from_logits`` of logits [N, R, V], ``chunk`` positions at a time (a
    logged statistic: no gradient)."""
    flat = logits.flatten(0, 1)
    parts = [
        entropy_from_logits(flat[start : start + chunk], temperature)
        for start in range(0, flat.shape[0], chunk)
    ]
    return torch.cat(parts).view(logits.shape[:-1]) if parts else flat.new_zeros(logits.shape[:-1])
