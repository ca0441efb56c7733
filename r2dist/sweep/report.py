"""The sweep's report: every variant's held-out figures and its paired difference to the
baseline, beside the paper's, as JSON, a Markdown table and one plot per group.

Pairing: the same held-out scenes and seed. The reward difference is over every
scene; the L2 difference (per-scene mean of the ``stp3`` errors at 0.5..3 s)
over the scenes both runs answer validly. Standard errors are those of the mean
of the per-scene differences, pooled over seeds.

One reward for all: every variant's answers are scored with the baseline's
reward config (its weights, transform and format switch) from the unweighted
terms each evaluation records, so a variant trained with a term switched off is
not credited for the penalty it no longer counts; its own evaluation's reward
stays in ``reward_own``.
"""

from __future__ import annotations

import json
import math
import statistics
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from r2dist.config import RewardConfig
from r2dist.rewards import combine_terms
from r2dist.rewards.terms import TERMS
from r2dist.sweep.spec import Sweep
from r2dist.tracking.keys import PERF_TOKENS_PER_S, timing

PROTOCOL = "stp3"
FIGURES = ("l2_1s", "l2_2s", "l2_3s", "l2_avg", "collision_avg")
STEP_TIME = timing("step")


def last_stage(run_dir: Path) -> str:
    """The last stage a run evaluated (its summary lists base and each stage)."""
    stages = json.loads((run_dir / "summary.json").read_text())["stages"]
    trained = [s for s in ("sft", "grpo") if s in stages]
    return trained[-1] if trained else "base"


def run_figures(run_dir: Path, reward: RewardConfig | None = None) -> tuple[dict[str, Any], dict[str, dict]]:
    """(figures, per-scene rows) of a run's last evaluation; with ``reward``, each row's
    ``total`` (and the figures' ``reward``) rescored under it."""
    stage = last_stage(run_dir)
    metrics = json.loads((run_dir / "summary.json").read_text())["stages"][stage]
    block = metrics[PROTOCOL]
    figures = {k: block.get(k) for k in FIGURES}
    own = metrics["reward"]["total"]
    figures.update(reward=own, reward_own=own, valid_rate=metrics["valid_rate"], stage=stage)
    figures.update(train_compute(run_dir / "metrics.jsonl"))
    rows_path = run_dir / "eval" / stage / "per_sample.jsonl"
    rows = {r["id"]: r for r in map(json.loads, rows_path.read_text().splitlines())}
    if reward is not None and not reward.custom and rows:
        rescore(rows, reward)
        figures["reward"] = statistics.fmean(r["total"] for r in rows.values())
    return figures, rows


def rescore(rows: dict[str, dict], reward: RewardConfig) -> None:
    """Each row's ``total`` under ``reward``, from the unweighted terms it records."""
    ordered = list(rows.values())
    terms = {name: np.array([r[name] for r in ordered], dtype=np.float64) for name in TERMS}
    valid = np.array([r["valid"] for r in ordered], dtype=bool)
    fmt = np.array([r["format"] for r in ordered], dtype=np.float64)
    totals, _, _ = combine_terms(terms, valid, fmt, reward)
    for row, total in zip(ordered, totals.tolist(), strict=True):
        row["total"] = total


def train_compute(metrics_path: Path) -> dict[str, float]:
    """The run's own training cost: step seconds and tokens summed over its steps.

    A sweep run trains one stage, so its step numbers are unique; a step logged
    twice (re-run after an interruption) counts once, as its last record.
    """
    steps: dict[int, dict] = {}
    if metrics_path.exists():
        for row in map(json.loads, metrics_path.read_text().splitlines()):
            if STEP_TIME in row:
                steps[row["step"]] = row
    seconds = sum(r[STEP_TIME] for r in steps.values())
    tokens = sum(r[STEP_TIME] * r.get(PERF_TOKENS_PER_S, 0.0) for r in steps.values())
    return {"train_steps": len(steps), "train_s": seconds, "train_tokens": tokens}


def mean_se(values: Sequence[float]) -> dict[str, float | int | None]:
    n = len(values)
    return {
        "mean": statistics.fmean(values) if n else None,
        "se": statistics.stdev(values) / math.sqrt(n) if n > 1 else None,
        "n": n,
    }


def paired(rows: dict[str, dict], base: dict[str, dict]) -> tuple[list[float], list[float]]:
    """Per-scene (reward, mean L2) differences to the baseline's rows."""
    if rows.keys() != base.keys():
        raise ValueError("the runs were evaluated on different scenes")
    reward = [rows[i]["total"] - base[i]["total"] for i in rows]
    both = [i for i in rows if rows[i]["valid"] and base[i]["valid"]]
    l2 = [statistics.fmean(rows[i]["l2"]) - statistics.fmean(base[i]["l2"]) for i in both]
    return reward, l2


def build_report(sweep: Sweep, out: Path) -> dict[str, Any]:
    """Figures per variant (mean over seeds, and the seed spread) with paired differences."""
    report: dict[str, Any] = {"sweep": sweep.name, "baseline": sweep.baseline, "seeds": sweep.seeds}
    yardstick = sweep.config(sweep.run_of(sweep.baseline, sweep.seeds[0])).reward
    report["reward_weights"] = dict(yardstick.weights)
    base_rows = {
        seed: run_figures(Path(sweep.run_of(sweep.baseline, seed).output_dir), yardstick)[1]
        for seed in sweep.seeds
    }
    variants = {}
    for name, variant in sweep.variants.items():
        per_seed, d_reward, d_l2 = [], [], []
        for seed in sweep.seeds:
            figures, rows = run_figures(Path(sweep.run_of(name, seed).output_dir), yardstick)
            r, l2 = paired(rows, base_rows[seed])
            per_seed.append(figures)
            d_reward += r
            d_l2 += l2
        variants[name] = {
            "group": variant.group,
            "paper_l2": variant.paper_l2,
            "figures": _over_seeds(per_seed),
            "per_seed": per_seed,
            "vs_baseline": {"reward": mean_se(d_reward), "l2_m": mean_se(d_l2)},
        }
    report["variants"] = variants
    _agreement(report, sweep)
    return report


def _over_seeds(per_seed: list[dict]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key in (*FIGURES, "reward", "reward_own", "valid_rate", "train_steps", "train_s", "train_tokens"):
        values = [f[key] for f in per_seed if f[key] is not None]
        out[key] = statistics.fmean(values) if values else None
        if len(values) > 1:
            out[f"{key}_seed_std"] = statistics.stdev(values)
    return out


def _agreement(report: dict[str, Any], sweep: Sweep) -> None:
    """Whether each variant moves L2 the way the paper's table does (vs the same baseline).

    ``agrees`` is "yes" or "no" only for an effect beyond two standard errors of its
    paired difference, and "n.s." otherwise: a sign inside the noise agrees with nothing.
    """
    base = report["variants"][sweep.baseline]["paper_l2"]
    for name, v in report["variants"].items():
        stat = v["vs_baseline"]["l2_m"]
        v["significant"] = significant(stat) if name != sweep.baseline else None
        if name == sweep.baseline or base is None or v["paper_l2"] is None or stat["mean"] is None:
            v["paper_direction"] = v["agrees"] = None
            continue
        theirs, ours = v["paper_l2"] - base, stat["mean"]
        v["paper_direction"] = _arrow(theirs)
        if not v["significant"]:
            v["agrees"] = "n.s."
        else:
            v["agrees"] = "yes" if theirs * ours > 0 else "no"


def significant(stat: dict) -> bool:
    """A paired mean difference beyond two of its standard errors (about 5 % two-sided)."""
    return stat["mean"] is not None and stat["se"] is not None and abs(stat["mean"]) > 2 * stat["se"]


def _arrow(delta: float) -> str:
    return "↑" if delta > 0 else "↓" if delta < 0 else "="


def markdown(report: dict[str, Any]) -> str:
    """The table: figures, paired differences (L2 ↑ is worse), the paper's L2 and direction."""
    spread = len(report["seeds"]) > 1  # the seed spread of L2 avg, beside it
    head = (
        "| variant | group | L2 1 s | L2 2 s | L2 3 s | L2 avg |"
        + (" L2 avg seed s.d. |" if spread else "")
        + " collision avg | reward (baseline's) | Δ reward (± s.e.) | Δ L2 m (± s.e.) | ours | paper L2 |"
        " paper | agrees | steps | train s |"
    )
    lines = [head, "|" + "---|" * (17 if spread else 16)]
    for name, v in report["variants"].items():
        f, d = v["figures"], v["vs_baseline"]
        ours = d["l2_m"]["mean"]
        cells = [
            name, v["group"], *(_num(f[k]) for k in ("l2_1s", "l2_2s", "l2_3s", "l2_avg")),
            *([_num(f.get("l2_avg_seed_std"))] if spread else []),
            _num(f["collision_avg"], ".2f"), _num(f["reward"]),
            _pm(d["reward"]), _pm(d["l2_m"]),
            "" if name == report["baseline"] or ours is None
            else _arrow(ours) if v["significant"] else "≈",
            _num(v["paper_l2"], ".2f"), v["paper_direction"] or "", v["agrees"] or "",
            _num(f["train_steps"], ".0f"), _num(f["train_s"], ".0f"),
        ]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _num(value: float | None, spec: str = ".3f") -> str:
    return "–" if value is None else format(value, spec)


def _pm(stat: dict) -> str:
    if stat["mean"] is None:
        return "–"
    se = "" if stat["se"] is None else f" ± {stat['se']:.3f}"
    return f"{stat['mean']:+.3f}{se}"


def plots(report: dict[str, Any], out: Path) -> list[Path]:
    """One figure per group: each variant's paired L2 difference with its error bar."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups: dict[str, list[str]] = {}
    for name, v in report["variants"].items():
        if v["group"] and name != report["baseline"]:
            groups.setdefault(v["group"], []).append(name)
    written = []
    for group, names in groups.items():
        stats = [report["variants"][n]["vs_baseline"]["l2_m"] for n in names]
        fig, ax = plt.subplots(figsize=(1.2 + 0.9 * len(names), 3.2))
        ax.bar(names, [s["mean"] or 0.0 for s in stats], yerr=[s["se"] or 0.0 for s in stats], capsize=4)
        for i, stat in enumerate(stats):
            if stat["mean"] is None:  # no scene answered validly by both runs
                ax.text(i, 0.0, "no valid\nanswers", ha="center", va="bottom", fontsize=8)
        ax.axhline(0.0, color="black", linewidth=0.8)
        ax.set_ylabel(f"Δ L2 vs {report['baseline']} (m)")
        ax.set_title(group)
        ax.tick_params(axis="x", rotation=30)
        fig.tight_layout()
        path = out / f"ablation_{group}.png"
        fig.savefig(path, dpi=120)
        plt.close(fig)
        written.append(path)
    return written


def write_report(sweep: Sweep, out: Path) -> dict[str, Any]:
    report = build_report(sweep, out)
    (out / "report.json").write_text(json.dumps(report, indent=1))
    (out / "report.md").write_text(markdown(report))
    report["plots"] = [str(p) for p in plots(report, out)]
    return report
