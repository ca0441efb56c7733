"""Stage-1 next-token cross-entropy on the assistant response (docs/method.md §2)."""

from __future__ import annotations

from torch import Tensor


def sft_loss(logp: Tensor, mask: Tensor, global_num_tokens: int | None = None) -> Tensor:
    """Mean negative log-likelihood of the response tokens: ``logp`` [N, R] holds log p
    of each response token (``chunked_logprobs`` at T = 1), ``mask`` [N, R] marks real
    tokens, so prompt, image and padding positions never enter.

    Under gradient accumulation pass the whole batch's response token count as
    ``global_num_tokens`` so the micro-batch losses sum to the full-batch loss.
    """
    if logp.dim() != 2 or logp.shape != mask.shape:
        raise ValueError(f"logp {tuple(logp.shape)} and mask {tuple(mask.shape)} differ")
    total = -logp.masked_fill(~mask, 0.0).sum()
    count = global_num_tokens if global_num_tokens is not None else int(mask.sum())
    return total / max(count, 1)
