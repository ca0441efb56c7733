"""Group-relative advantages (docs/method.md §3): one scalar per response."""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from r2dist.algo.lookup import select
from r2dist.tracking import keys

# centred rewards [B, G] (float64), eps -> advantages [B, G]
StdMode = Callable[[Tensor, float], Tensor]


def _sample_std(centred: Tensor, eps: float) -> Tensor:
    # Unbiased (ddof=1), as TRL computes it. G = 1 gives 0/0 here; the caller
    # zeroes such groups because they are constant.
    var = centred.square().sum(-1, keepdim=True) / (centred.shape[-1] - 1)
    return centred / (var.sqrt() + eps)


def _population_std(centred: Tensor, eps: float) -> Tensor:
    var = centred.square().mean(-1, keepdim=True)
    return centred / (var.sqrt() + eps)


def _no_std(centred: Tensor, eps: float) -> Tensor:
    # Dr. GRPO: no division, so no eps either.
    return centred


STD_MODES: dict[str, StdMode] = {
    "sample": _sample_std,
    "population": _population_std,
    "none": _no_std,
}


def _grouped(rewards: Tensor, group_size: int) -> Tensor:
    """[B*G] -> [B, G] float64 (prompt-major rows), with the shape checks."""
    if rewards.dim() != 1:
        raise ValueError(f"rewards must be 1-D [B*G], got shape {tuple(rewards.shape)}")
    if group_size < 1 or rewards.numel() % group_size:
        raise ValueError(f"{rewards.numel()} rewards do not split into groups of {group_size}")
    grouped = rewards.detach().to(torch.float64).reshape(-1, group_size)
    if not torch.isfinite(grouped).all():
        bad = int((~torch.isfinite(grouped)).sum())
        raise ValueError(f"{bad} non-finite rewards; rewards must be finite")
    return grouped


def _is_constant(grouped: Tensor) -> Tensor:
    """[B, 1] bool: the group's rewards are all exactly equal."""
    return grouped.amax(-1, keepdim=True) == grouped.amin(-1, keepdim=True)


def group_advantages(
    rewards: Tensor, group_size: int, std_mode: str = "sample", eps: float = 1e-6
) -> Tensor:
    """A_i = (r_i - mean) / (std + eps) within each consecutive group of G rows.

    Computed in float64 and returned in the rewards' float dtype. A constant
    group is set to exactly 0: its float mean can miss the common value by an
    ulp, which divided by eps would otherwise leak a spurious advantage.
    """
    scale = select(STD_MODES, std_mode, "advantage std mode")
    grouped = _grouped(rewards, group_size)
    adv = scale(grouped - grouped.mean(-1, keepdim=True), eps)
    adv = torch.where(_is_constant(grouped), torch.zeros_like(adv), adv)
    dtype = rewards.dtype if rewards.is_floating_point() else torch.get_default_dtype()
    return adv.reshape(-1).to(dtype)


def group_stats(rewards: Tensor, group_size: int) -> dict[str, float]:
    """Reward diagnostics: mean within-group (sample) std, share of flat groups.

    ``reward/frac_zero_std`` is the fraction of groups that teach nothing. The mean
    reward is the RewardBatch's ``reward/total/mean``, not repeated here.
    """
    grouped = _grouped(rewards, group_size)
    constant = _is_constant(grouped).squeeze(-1)
    if group_size > 1:
        std = grouped.std(-1, correction=1)
    else:
        std = torch.zeros(grouped.shape[0], dtype=grouped.dtype)
    std = torch.where(constant, torch.zeros_like(std), std)
    return {
        keys.REWARD_GROUP_STD: float(std.mean()),
        keys.REWARD_FRAC_ZERO_STD: float(constant.double().mean()),
    }
