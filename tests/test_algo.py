"""r2dist.algo: hand-worked cases and properties of the GRPO / SFT math."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from r2dist.algo import (
    AGG_MODES,
    KL_ESTIMATORS,
    STD_MODES,
    aggregate,
    check_algorithm_config,
    chunked_entropy,
    chunked_logprobs,
    count_normalizers,
    entropy_from_logits,
    group_advantages,
    group_stats,
    grpo_loss,
    kl_penalty,
    sft_loss,
    token_logprobs,
)
from r2dist.config import AlgorithmConfig
from r2dist.tracking import keys

EPS = 1e-6
MODES = sorted(AGG_MODES)
SLOW = settings(max_examples=40, deadline=None)


def t(x, dtype=torch.float64):
    return torch.tensor(x, dtype=dtype)


# ---------------------------------------------------------------- advantages


def test_advantages_hand_case_sample_population_none():
    r = t([1.0, 2.0, 3.0, 3.0, 3.0, 3.0])
    # Group 0: mean 2, centred [-1, 0, 1]; sample var (1+0+1)/2 = 1, std 1.
    a = group_advantages(r, 3, "sample")
    assert torch.allclose(a[:3], t([-1.0, 0.0, 1.0]) / (1 + EPS), atol=1e-12)
    # Group 1 is constant: exactly zero.
    assert torch.equal(a[3:], torch.zeros(3, dtype=r.dtype))
    # Population var 2/3, std sqrt(2/3) ~ 0.8165 -> +-1.2247.
    p = group_advantages(r, 3, "population")
    assert torch.allclose(p[:3], t([-1.0, 0.0, 1.0]) / (math.sqrt(2 / 3) + EPS), atol=1e-12)
    # Dr. GRPO: just r - mean.
    n = group_advantages(r, 3, "none")
    assert torch.equal(n, t([-1.0, 0.0, 1.0, 0.0, 0.0, 0.0]))


@pytest.mark.parametrize("mode", sorted(STD_MODES))
def test_constant_group_is_exactly_zero_despite_rounding(mode):
    # mean([0.1]*3) in float64 is 0.10000000000000002, not 0.1: without the
    # explicit zeroing, -1.4e-17 / (0 + 1e-6) would leak through.
    r = torch.full((3,), 0.1, dtype=torch.float64)
    assert torch.equal(group_advantages(r, 3, mode), torch.zeros(3, dtype=torch.float64))


def test_advantages_dtype_and_group_of_one():
    r = t([1.0, 5.0], torch.float32)
    a = group_advantages(r, 1, "sample")  # G = 1: every group constant, no 0/0
    assert a.dtype == torch.float32 and torch.equal(a, torch.zeros(2))
    assert group_advantages(torch.tensor([0, 1]), 2).dtype == torch.get_default_dtype()


def test_advantages_bad_input():
    with pytest.raises(ValueError, match="groups of 4"):
        group_advantages(t([1.0, 2.0, 3.0]), 4)
    with pytest.raises(ValueError, match="valid: none, population, sample"):
        group_advantages(t([1.0, 2.0]), 2, "unbiased")
    with pytest.raises(ValueError, match="non-finite"):
        group_advantages(t([1.0, float("nan")]), 2)


def test_group_stats_hand_case():
    s = group_stats(t([1.0, 2.0, 3.0, 3.0, 3.0, 3.0]), 3)
    # Means 2 and 3 -> 2.5; sample stds 1 and 0 -> 0.5; one of two groups flat.
    assert s == {keys.REWARD_GROUP_STD: 0.5, keys.REWARD_FRAC_ZERO_STD: 0.5}


grid = st.integers(-16, 16).map(lambda k: k / 4)  # exact in binary: shifts stay exact


@st.composite
def grouped_rewards(draw):
    g = draw(st.integers(2, 6))
    b = draw(st.integers(1, 4))
    return t(draw(st.lists(grid, min_size=g * b, max_size=g * b))), g


@SLOW
@given(grouped_rewards(), st.sampled_from(sorted(STD_MODES)), grid)
def test_advantages_sum_to_zero_and_shift_invariant(rg, mode, shift):
    r, g = rg
    a = group_advantages(r, g, mode)
    assert torch.allclose(
        a.reshape(-1, g).sum(-1), torch.zeros(len(r) // g, dtype=r.dtype), atol=1e-9
    )
    assert torch.allclose(group_advantages(r + shift, g, mode), a, atol=1e-9)


@SLOW
@given(grouped_rewards(), st.floats(0.1, 10.0))
def test_advantages_scale_invariant_except_none(rg, c):
    r, g = rg
    for mode in ("sample", "population"):
        # Only eps breaks exact invariance; unequal grid groups have std >= 0.1.
        assert torch.allclose(
            group_advantages(c * r, g, mode), group_advantages(r, g, mode), atol=1e-4
        )
    assert torch.allclose(group_advantages(c * r, g, "none"), c * group_advantages(r, g, "none"))


# ---------------------------------------------------------------- KL


def test_kl_estimators_hand_case():
    logp, ref = t([0.0]), t([math.log(2.0)])
    # k3: d = ref - logp = log 2, exp(d) - d - 1 = 2 - log 2 - 1 ~ 0.30685.
    assert torch.allclose(kl_penalty(logp, ref, "k3"), t([1.0 - math.log(2.0)]))
    assert torch.allclose(kl_penalty(logp, ref, "k1"), t([-math.log(2.0)]))
    assert torch.allclose(kl_penalty(logp, ref, "k2"), t([0.5 * math.log(2.0) ** 2]))
    with pytest.raises(ValueError, match="valid: k1, k2, k3"):
        kl_penalty(logp, ref, "k4")
    with pytest.raises(ValueError, match="clamp"):
        kl_penalty(logp, ref, "k3", clamp=0.0)


@pytest.mark.parametrize("estimator", sorted(KL_ESTIMATORS))
@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_kl_huge_differences_stay_finite(estimator, dtype):
    logp = torch.tensor([0.0, -1e4, -50.0, -3.0], dtype=dtype, requires_grad=True)
    ref = torch.tensor([-1e4, 0.0, -3.0, -50.0], dtype=dtype)
    for clamp in (None, 10.0):
        kl = kl_penalty(logp, ref, estimator, clamp)
        (grad,) = torch.autograd.grad(kl.sum(), logp)
        assert torch.isfinite(kl).all() and torch.isfinite(grad).all()
        if clamp is not None:
            assert kl.abs().max() <= clamp
    # d = 1e4 clamps to 20 before exp, then the value clamps to exactly 10.
    assert kl_penalty(logp, ref, "k3", 10.0)[1].item() == 10.0


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_k3_nonnegative_for_tiny_log_ratios(dtype):
    # Naive exp(d) - d - 1 rounds below zero for d ~ 3e-8 (float32) or 2e-3 (bf16).
    d = torch.logspace(-9, -1, 2000, dtype=torch.float64).to(dtype)
    d = torch.cat([d, -d])
    assert (kl_penalty(torch.zeros_like(d), d, "k3") >= 0).all()


def test_k3_gradient_hand_case():
    # d/dlogp (e^d - d - 1) with d = ref - logp is 1 - e^d; at d = log 2 that is -1.
    logp = t([0.0]).requires_grad_()
    (grad,) = torch.autograd.grad(kl_penalty(logp, t([math.log(2.0)]), "k3").sum(), logp)
    assert torch.allclose(grad, t([-1.0]))


@SLOW
@given(
    st.lists(st.floats(-30.0, 0.0), min_size=1, max_size=20),
    st.lists(st.one_of(st.just(0.0), st.floats(1e-3, 30.0), st.floats(-30.0, -1e-3)), min_size=20),
)
def test_k3_nonnegative_and_zero_iff_equal(logps, deltas):
    logp = t(logps, torch.float32)
    ref = logp + t(deltas[: len(logps)], torch.float32)
    kl = kl_penalty(logp, ref, "k3")
    assert (kl >= 0).all()
    assert torch.equal(kl == 0, logp == ref)


# ---------------------------------------------------------------- aggregation

X = t([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
M = torch.tensor([[1, 1, 0], [1, 0, 0]])


def test_aggregate_modes_hand_case():
    # Row means (1+2)/2 = 1.5 and 4/1 = 4 -> (1.5 + 4)/2 = 2.75.
    assert aggregate(X, M, "seq-mean-token-mean").item() == pytest.approx(2.75)
    # All valid tokens: (1 + 2 + 4)/3 = 7/3.
    assert aggregate(X, M, "token-mean").item() == pytest.approx(7 / 3)
    # Row sums over norm_length 4: (3/4 + 4/4)/2 = 0.875.
    assert aggregate(X, M, "seq-mean-token-sum-norm", 4).item() == pytest.approx(0.875)
    assert count_normalizers(M) == (2, 3)


def test_aggregate_ignores_garbage_and_empty_rows():
    x = X.clone()
    x[0, 2], x[1, 1] = float("nan"), float("inf")
    assert aggregate(x, M.bool(), "seq-mean-token-mean").item() == pytest.approx(2.75)
    m = torch.tensor([[1, 1, 0], [0, 0, 0]])
    # The empty row is not a response: 1.5, 3/2, (3/4)/1.
    assert aggregate(X, m, "seq-mean-token-mean").item() == pytest.approx(1.5)
    assert aggregate(X, m, "token-mean").item() == pytest.approx(1.5)
    assert aggregate(X, m, "seq-mean-token-sum-norm", 4).item() == pytest.approx(0.75)


def test_aggregate_bad_input():
    with pytest.raises(ValueError, match="valid: seq-mean-token-mean, seq-mean-token-sum-norm"):
        aggregate(X, M, "mean")
    with pytest.raises(ValueError, match="norm_length"):
        aggregate(X, M, "seq-mean-token-sum-norm", 0)
    with pytest.raises(ValueError, match=r"\[N, L\]"):
        aggregate(X, M[:, :2], "token-mean")


@st.composite
def masked_batch(draw):
    n, length = draw(st.integers(1, 5)), draw(st.integers(1, 4))
    bits = draw(st.lists(st.booleans(), min_size=n * length, max_size=n * length))
    return torch.tensor(bits).reshape(n, length)


@SLOW
@given(masked_batch(), st.sampled_from(MODES))
def test_no_nan_for_fully_masked_rows(mask, mode):
    x = torch.randn(mask.shape, dtype=torch.float64, requires_grad=True)
    loss = aggregate(x, mask, mode, norm_length=4)
    (grad,) = torch.autograd.grad(loss, x)
    assert torch.isfinite(loss) and torch.isfinite(grad).all()
    assert (grad[~mask] == 0).all()


def _micro_splits():
    return [slice(0, 1), slice(1, 4), slice(4, 7)]  # uneven on purpose


def _ragged_mask(length):
    lengths = torch.tensor([5, 0, 3, 1, 5, 2, 0])  # 7 responses, two empty (padding)
    return torch.arange(length)[None, :] < lengths[:, None]


@pytest.mark.parametrize("mode", MODES)
def test_aggregate_micro_batches_sum_to_full_batch(mode):
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(7, 5, dtype=torch.float64, generator=gen)
    mask = _ragged_mask(5)
    seqs, tokens = count_normalizers(mask)
    full = aggregate(x, mask, mode, 6)
    parts = sum(aggregate(x[s], mask[s], mode, 6, seqs, tokens) for s in _micro_splits())
    assert torch.allclose(parts, full, atol=1e-12)


# ---------------------------------------------------------------- GRPO loss


def cfg(**kw):
    return AlgorithmConfig(**{"kl_coef": 0.0, "loss_agg": "token-mean", **kw})


def test_clipped_loss_hand_case():
    # Two one-token responses at ratio 1.5, eps 0.2 (clip range [0.8, 1.2]).
    old = t([[0.0], [0.0]])
    logp = (old + math.log(1.5)).requires_grad_()
    adv = t([1.0, -1.0])
    loss, stats = grpo_loss(logp, old, None, adv, torch.ones(2, 1), cfg())
    # A=+1: min(1.5, 1.2) = 1.2 -> pg -1.2 (clipped, no gradient).
    # A=-1: min(-1.5, -1.2) = -1.5 -> pg +1.5 (unclipped). Token mean: 0.15.
    assert loss.item() == pytest.approx(0.15)
    assert stats["pg_loss"].item() == pytest.approx(0.15)
    assert stats["clipfrac"].item() == pytest.approx(0.5)
    assert stats["ratio_mean"].item() == pytest.approx(1.5)
    assert "kl" not in stats
    # d pg / d logp = -A * ratio = 1.5 for row 1, over 2 tokens -> 0.75.
    (grad,) = torch.autograd.grad(loss, logp)
    assert torch.allclose(grad, t([[0.0], [0.75]]))


def test_low_clip_hand_case():
    # ratio 0.5 with A = -1: min(-0.5, 0.8 * -1) = -0.8 -> pg 0.8, clipped.
    old = t([[0.0]])
    loss, stats = grpo_loss(old + math.log(0.5), old, None, t([-1.0]), torch.ones(1, 1), cfg())
    assert loss.item() == pytest.approx(0.8) and stats["clipfrac"].item() == 1.0


@pytest.mark.parametrize("mode", MODES)
def test_gradient_at_ratio_one(mode):
    # ratio == 1 in value, so d loss / d logp = -A * d ratio / d logp / count = -A / count.
    logp = t([[-1.0, -2.0, -0.5], [-0.3, -9.0, -9.0]]).requires_grad_()
    old = logp.detach().clone()
    adv = t([2.0, -1.0])
    mask = torch.tensor([[1, 1, 1], [1, 0, 0]])
    loss, _ = grpo_loss(logp, old, None, adv, mask, cfg(loss_agg=mode), norm_length=4)
    (grad,) = torch.autograd.grad(loss, logp)
    # Per-token weight of each mode: seq-mean-token-mean 1/(|o_i| * 2 responses),
    # token-mean 1/4 tokens, sum-norm 1/(4 norm_length * 2 responses).
    weight = {
        "seq-mean-token-mean": t([[1 / 6] * 3, [1 / 2, 0, 0]]),
        "token-mean": t([[1 / 4] * 3, [1 / 4, 0, 0]]),
        "seq-mean-token-sum-norm": t([[1 / 8] * 3, [1 / 8, 0, 0]]),
    }[mode]
    assert torch.allclose(grad, -adv[:, None] * weight)


def test_kl_term_enters_loss_and_gradient():
    # One token, ratio 1, A = 0: loss = beta * k3 with d = log 2 -> 0.04 * (1 - log 2).
    logp = t([[0.0]]).requires_grad_()
    ref = t([[math.log(2.0)]])
    c = cfg(kl_coef=0.04)
    loss, stats = grpo_loss(logp, logp.detach(), ref, t([0.0]), torch.ones(1, 1), c)
    assert loss.item() == pytest.approx(0.04 * (1 - math.log(2.0)))
    assert stats["kl"].item() == pytest.approx(1 - math.log(2.0))
    (grad,) = torch.autograd.grad(loss, logp)
    assert torch.allclose(grad, t([[0.04 * -1.0]]))  # beta * (1 - e^d) = -0.04
    # beta = 0: KL is logged but not in the loss.
    loss0, stats0 = grpo_loss(logp, logp.detach(), ref, t([0.0]), torch.ones(1, 1), cfg())
    assert loss0.item() == 0.0 and stats0["kl"].item() == pytest.approx(1 - math.log(2.0))


def test_grpo_loss_padding_garbage_and_errors():
    logp = t([[-1.0, float("-inf")]]).requires_grad_()
    old = t([[-1.0, float("-inf")]])
    mask = torch.tensor([[True, False]])
    loss, stats = grpo_loss(logp, old, old, t([1.0]), mask, cfg(kl_coef=0.1))
    (grad,) = torch.autograd.grad(loss, logp)
    assert torch.isfinite(loss) and torch.isfinite(grad).all()
    assert all(torch.isfinite(v) for v in stats.values())
    with pytest.raises(ValueError, match="needs ref_logp"):
        grpo_loss(logp, old, None, t([1.0]), mask, cfg(kl_coef=0.1))
    with pytest.raises(ValueError, match="advantages"):
        grpo_loss(logp, old, None, t([1.0, 2.0]), mask, cfg())


@pytest.mark.parametrize("mode", MODES)
def test_grpo_micro_batches_match_full_batch(mode):
    gen = torch.Generator().manual_seed(1)
    shape = (7, 5)
    logp = (-torch.rand(shape, dtype=torch.float64, generator=gen)).requires_grad_()
    old = logp.detach() + 0.3 * torch.randn(shape, dtype=torch.float64, generator=gen)
    ref = logp.detach() + 0.3 * torch.randn(shape, dtype=torch.float64, generator=gen)
    adv = torch.randn(7, dtype=torch.float64, generator=gen)
    mask = _ragged_mask(5)
    c = cfg(loss_agg=mode, kl_coef=0.04)
    seqs, tokens = count_normalizers(mask)
    full, _ = grpo_loss(logp, old, ref, adv, mask, c, 6)
    (g_full,) = torch.autograd.grad(full, logp)
    parts = [
        grpo_loss(logp[s], old[s], ref[s], adv[s], mask[s], c, 6, seqs, tokens)[0]
        for s in _micro_splits()
    ]
    (g_parts,) = torch.autograd.grad(sum(parts), logp)
    assert torch.allclose(sum(parts), full, atol=1e-12)
    assert torch.allclose(g_parts, g_full, atol=1e-12)


def test_check_algorithm_config():
    check_algorithm_config(AlgorithmConfig())
    with pytest.raises(ValueError, match="algorithm.loss_agg"):
        check_algorithm_config(AlgorithmConfig(loss_agg="sum"))
    with pytest.raises(ValueError, match="clip_eps_low"):
        check_algorithm_config(AlgorithmConfig(clip_eps_low=1.0))


# ---------------------------------------------------------------- logits helpers


def test_token_logprobs_and_entropy_hand_case():
    # V = 2, logits [0, ln 3] -> p = [1/4, 3/4].
    logits = t([[[0.0, math.log(3.0)], [0.0, math.log(3.0)]]], torch.float32)
    lp = token_logprobs(logits, torch.tensor([[0, 1]]))
    assert torch.allclose(lp, t([[math.log(0.25), math.log(0.75)]], torch.float32))
    # H = -(1/4 ln 1/4 + 3/4 ln 3/4) ~ 0.5623.
    h = -(0.25 * math.log(0.25) + 0.75 * math.log(0.75))
    assert torch.allclose(entropy_from_logits(logits), torch.full((1, 2), h))
    # Uniform over V: H = ln V.
    assert torch.allclose(
        entropy_from_logits(torch.zeros(2, 3, 7)), torch.full((2, 3), math.log(7))
    )


@pytest.mark.parametrize("temperature", [1.0, 0.5])
def test_tempered_logprobs_kl_and_entropy_hand_case(temperature):
    # V = 3. Policy logits z = [ln 4, ln 2, 0], reference logits r = [ln 2, ln 2, 0];
    # the sampled token is 0. softmax(z / T) with z / T = ln(4^(1/T)), ...:
    #   T = 1:   p = [4, 2, 1] / 7,    q = [2, 2, 1] / 5
    #   T = 0.5: p = [16, 4, 1] / 21,  q = [4, 4, 1] / 9
    # so log p(0) = ln 4/7 (T = 1), ln 16/21 (T = 0.5); log q(0) = ln 2/5, ln 4/9.
    # k3 with d = log q - log p: exp(d) - d - 1, where
    #   T = 1:   exp(d) = (2/5) / (4/7) = 7/10  -> k3 = 7/10 - ln(7/10) - 1   ~ 0.05667
    #   T = 0.5: exp(d) = (4/9) / (16/21) = 7/12 -> k3 = 7/12 - ln(7/12) - 1 ~ 0.12233
    # Entropy of p: H = ln S - sum_v p_v ln w_v for p = w / S:
    #   T = 1:   ln 7 - (4 ln 4 + 2 ln 2) / 7   = ln 7 - 10 ln 2 / 7  ~ 0.95570
    #   T = 0.5: ln 21 - (16 ln 16 + 4 ln 4) / 21 = ln 21 - 24 ln 2 / 7 ~ 0.66802
    hand = {
        1.0: (math.log(4 / 7), math.log(2 / 5), 7 / 10, math.log(7) - 10 * math.log(2) / 7),
        0.5: (math.log(16 / 21), math.log(4 / 9), 7 / 12, math.log(21) - 24 * math.log(2) / 7),
    }
    logp_want, ref_want, ratio, h_want = hand[temperature]
    z = t([[[math.log(4.0), math.log(2.0), 0.0]]])
    r = t([[[math.log(2.0), math.log(2.0), 0.0]]])
    token = torch.tensor([[0]])
    logp = token_logprobs(z, token, temperature)
    ref = token_logprobs(r, token, temperature)
    assert logp.item() == pytest.approx(logp_want, abs=1e-6)
    assert ref.item() == pytest.approx(ref_want, abs=1e-6)
    k3 = kl_penalty(logp, ref, "k3").item()
    assert k3 == pytest.approx(ratio - math.log(ratio) - 1, abs=1e-6)
    assert k3 == pytest.approx({1.0: 0.05667, 0.5: 0.12233}[temperature], abs=1e-5)
    assert entropy_from_logits(z, temperature).item() == pytest.approx(h_want, abs=1e-6)
    assert h_want == pytest.approx({1.0: 0.95570, 0.5: 0.66802}[temperature], abs=1e-5)


def test_tempered_logprobs_gradient_and_bad_temperature():
    gen = torch.Generator().manual_seed(4)
    logits = torch.randn(2, 3, 5, dtype=torch.float64, generator=gen).requires_grad_()
    targets = torch.randint(0, 5, (2, 3), generator=gen)
    ours = token_logprobs(logits, targets, 0.6)
    ref = torch.log_softmax(logits / 0.6, -1).gather(-1, targets[..., None]).squeeze(-1)
    (g1,) = torch.autograd.grad(ours.sum(), logits)
    (g2,) = torch.autograd.grad(ref.float().sum(), logits)
    assert torch.allclose(ours, ref.float(), atol=1e-6) and torch.allclose(g1, g2, atol=1e-6)
    with pytest.raises(ValueError, match="temperature must be > 0"):
        token_logprobs(logits, targets, 0.0)


def test_token_logprobs_match_log_softmax_with_gradient():
    gen = torch.Generator().manual_seed(2)
    logits = torch.randn(3, 4, 11, generator=gen).requires_grad_()
    targets = torch.randint(0, 11, (3, 4), generator=gen)
    ref = torch.log_softmax(logits, -1).gather(-1, targets[..., None]).squeeze(-1)
    ours = token_logprobs(logits, targets)
    assert torch.allclose(ours, ref, atol=1e-6)
    w = torch.randn(3, 4, generator=gen)
    (g1,) = torch.autograd.grad((ours * w).sum(), logits)
    (g2,) = torch.autograd.grad((ref * w).sum(), logits)
    assert torch.allclose(g1, g2, atol=1e-6)
    bf = token_logprobs(logits.detach().bfloat16(), targets)
    assert bf.dtype == torch.float32


# ---------------------------------------------------------------- SFT


def test_sft_loss_hand_case():
    # Two response tokens of p = 3/4 each and a padded one (any value, masked).
    logp = t([[math.log(0.75), math.log(0.75), -50.0]], torch.float32)
    mask = torch.tensor([[True, True, False]])
    assert sft_loss(logp, mask).item() == pytest.approx(-math.log(0.75), rel=1e-6)
    empty = sft_loss(logp.requires_grad_(), torch.zeros(1, 3, dtype=torch.bool))
    (grad,) = torch.autograd.grad(empty, logp)
    assert empty.item() == 0.0 and torch.isfinite(grad).all()


def test_sft_micro_batches_sum_to_full_batch():
    gen = torch.Generator().manual_seed(3)
    logp = -torch.rand(5, 6, dtype=torch.float64, generator=gen)
    mask = torch.rand(5, 6, generator=gen) > 0.3
    mask[1] = False
    full = sft_loss(logp, mask)
    n = int(mask.sum())
    parts = sum(sft_loss(logp[s], mask[s], n) for s in (slice(0, 2), slice(2, 5)))
    assert torch.allclose(parts.double(), full.double(), atol=1e-6)


@pytest.mark.parametrize("temperature", [1.0, 0.7])
def test_chunked_logprobs_and_entropy_equal_the_whole_computation(temperature):
    gen = torch.Generator().manual_seed(5)
    logits = torch.randn(3, 7, 11, generator=gen, requires_grad=True)
    targets = torch.randint(0, 11, (3, 7), generator=gen)
    weights = torch.randn(3, 7, generator=gen)
    whole = token_logprobs(logits, targets, temperature)
    (want,) = torch.autograd.grad((whole * weights).sum(), logits)
    chunked = chunked_logprobs(logits, targets, temperature, chunk=4)  # 21 positions: 6 chunks
    (got,) = torch.autograd.grad((chunked * weights).sum(), logits)
    torch.testing.assert_close(chunked, whole, rtol=0, atol=1e-6)
    torch.testing.assert_close(got, want, rtol=0, atol=1e-6)
    torch.testing.assert_close(
        chunked_entropy(logits, temperature, chunk=4),
        entropy_from_logits(logits, temperature).detach(),
        rtol=0,
        atol=1e-6,
    )
