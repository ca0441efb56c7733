"""The sweep report's statistics: paired differences within a seed, seed means across
seeds, Holm's correction over a report's comparisons, and a loss trend.

Within one seed the unit is the held-out scene (the same scenes for both runs); its
standard error is the evaluation's, blind to training noise. Across K seeds the unit
is the seed: each seed's paired mean is one observation, so the standard error is
that of K numbers and the interval a t interval with K - 1 degrees of freedom
(pooling every seed's scenes instead would ignore the spread between seeds).
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy import stats as sps

ALPHA = 0.05  # two-sided level of every interval and test in a report

Summary = dict[str, Any]


def mean_se(values: Sequence[float]) -> Summary:
    """Mean, standard error of the mean and count (None where undefined)."""
    n = len(values)
    return {
        "mean": statistics.fmean(values) if n else None,
        "se": statistics.stdev(values) / math.sqrt(n) if n > 1 else None,
        "n": n,
    }


def t_test(mean: float | None, se: float | None, df: int) -> Summary:
    """The (1 - ALPHA) t interval of ``mean`` and its two-sided p-value (t, ``df`` dof).

    A zero standard error (e.g. a run paired with itself) gives p = 1 for a zero mean and
    p = 0 otherwise; no standard error (one value) gives neither.
    """
    if mean is None or se is None or df < 1:
        return {"df": df, "ci": None, "p": None}
    if se == 0:
        return {"df": df, "ci": [mean, mean], "p": 1.0 if mean == 0 else 0.0}
    half = float(sps.t.ppf(1 - ALPHA / 2, df)) * se
    return {"df": df, "ci": [mean - half, mean + half], "p": float(2 * sps.t.sf(abs(mean) / se, df))}


def within_seed(diffs: Sequence[float]) -> Summary:
    """One seed's per-scene paired differences: mean, s.e. over scenes, t test (n - 1 dof)."""
    out = mean_se(diffs)
    return {**out, **t_test(out["mean"], out["se"], max(out["n"] - 1, 0))}


def robust(per_seed: Sequence[Summary]) -> bool:
    """Every seed's paired mean beyond two of its own standard errors, all of one sign."""
    if not per_seed or any(s["mean"] is None or s["se"] is None for s in per_seed):
        return False
    beyond = all(abs(s["mean"]) > 2 * s["se"] for s in per_seed)
    signs = {math.copysign(1.0, s["mean"]) for s in per_seed}
    return beyond and len(signs) == 1


def across_seeds(per_seed: Sequence[Summary]) -> Summary:
    """The comparison over seeds from each seed's ``within_seed`` summary.

    One seed: its per-scene figures (``basis`` "scenes", ``robust`` None: one seed cannot
    show training noise). K > 1 seeds: the mean of the seed means, their standard error
    (sd / sqrt K) and a t test with K - 1 dof (``basis`` "seeds").
    """
    per_seed = list(per_seed)
    if len(per_seed) == 1:
        return {**per_seed[0], "basis": "scenes", "robust": None, "per_seed": per_seed}
    means = [s["mean"] for s in per_seed]
    if any(m is None for m in means):
        out: Summary = {"mean": None, "se": None, "n": len(means)}
    else:
        out = mean_se(means)
    out.update(t_test(out["mean"], out["se"], len(means) - 1))
    return {**out, "basis": "seeds", "robust": robust(per_seed), "per_seed": per_seed}


def holm(pvalues: Mapping[str, float]) -> dict[str, float]:
    """Holm's step-down adjusted p-values (family-wise error at the level compared with).

    Sorted ascending, the i-th (1-based) of m becomes max over j <= i of min(1, (m-j+1) p_j).
    """
    order = sorted(pvalues, key=lambda k: pvalues[k])
    m, running, out = len(order), 0.0, {}
    for i, key in enumerate(order):
        running = max(running, min(1.0, (m - i) * pvalues[key]))
        out[key] = running
    return out


def trend(steps: Sequence[float], values: Sequence[float]) -> Summary:
    """Mean and least-squares slope per step of ``values`` over ``steps`` (None if < 2)."""
    n = len(values)
    if n < 2:
        return {"mean": statistics.fmean(values) if n else None, "slope_per_step": None, "n": n}
    slope = float(np.polyfit(np.asarray(steps, float), np.asarray(values, float), 1)[0])
    return {"mean": statistics.fmean(values), "slope_per_step": slope, "n": n}
