"""The sweep's report: every variant's held-out figures and its paired difference to the
baseline, beside the paper's, as JSON, a Markdown table, one plot per group of the
paired differences and one of held-out L2 against training seconds.

Pairing: the same held-out scenes and seed, on the per-scene quantity the table shows:
each scene's ``stp3`` L2 average (a fixed weighting of its six waypoint errors,
``STP3_WEIGHTS``; the table's L2 avg is the mean of it over the valid scenes), with the
1/2/3 s values beside it, and the scene's ``stp3`` collision average. L2 and collision
differences are over the scenes both runs answer validly, the reward difference over
every scene. Within a seed the standard error is over scenes; with several seeds it
is over the seeds' paired means (``r2dist.sweep.stats``). A variant run at fewer seeds
than the sweep is paired at its own seeds (at one seed, over scenes: the evaluation's
noise only), and each row says how many it has. Holm's correction over the
report's comparisons decides "ours" and "agrees".

One reward for all: every variant's answers are scored with the baseline's
reward config (its weights, transform and format switch) from the unweighted
terms each evaluation records, so a variant trained with a term switched off is
not credited for the penalty it no longer counts; its own evaluation's reward
stays in ``reward_own``.

Convergence: each run carries the trend of its training loss over its last
``TAIL_STEPS`` steps and its held-out L2 at every evaluation it logged, with the
training seconds spent by then.
"""

from __future__ import annotations

import json
import statistics
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from r2dist.config import RewardConfig
from r2dist.driving.kinematics import NUM_WAYPOINTS
from r2dist.driving.metrics import collision_by_protocol, horizon_values, l2_by_protocol
from r2dist.rewards import combine_terms
from r2dist.rewards.terms import TERMS
from r2dist.sweep import stats
from r2dist.sweep.spec import Sweep
from r2dist.tracking import keys
from r2dist.tracking.keys import PERF_TOKENS_PER_S, timing

PROTOCOL = "stp3"
FIGURES = ("l2_1s", "l2_2s", "l2_3s", "l2_avg", "collision_avg")
HORIZON_FIGURES = ("l2_1s", "l2_2s", "l2_3s")
STEP_TIME = timing("step")
EVAL_L2 = keys.eval_key(PROTOCOL, "l2_avg")
EVAL_VALID = keys.EVAL_VALID_RATE
TAIL_STEPS = 100  # the training-loss window a report shows
STAGE_LOSS = {"sft": keys.SFT_LOSS, "grpo": keys.ACTOR_PG_LOSS}
ROW_KEYS = ("id", "valid", "total", "l2", "collision")


class ReportError(ValueError):
    """A run directory the report cannot read: the message names the file, row and key."""


def stp3_weights() -> list[float]:
    """The weight of each waypoint's error in a scene's ``stp3`` L2 average (sums to 1)."""
    eye = np.eye(NUM_WAYPOINTS)
    return [float(np.mean(horizon_values(eye[k], PROTOCOL))) for k in range(NUM_WAYPOINTS)]


def last_stage(run_dir: Path) -> str:
    """The last stage a run evaluated (its summary lists base and each stage)."""
    trained = [s for s in ("sft", "grpo") if s in _summary(run_dir)]
    return trained[-1] if trained else "base"


def _summary(run_dir: Path) -> dict[str, Any]:
    path = run_dir / "summary.json"
    try:
        return json.loads(path.read_text())["stages"]
    except (OSError, ValueError, KeyError) as exc:
        raise ReportError(f"{path}: not a finished run's summary ({exc!r})") from None


def run_figures(run_dir: Path, reward: RewardConfig | None = None) -> tuple[dict[str, Any], dict[str, dict]]:
    """(figures, per-scene rows) of a run's last evaluation; with ``reward``, each row's
    ``total`` (and the figures' ``reward``) rescored under it."""
    stage = last_stage(run_dir)
    metrics = _summary(run_dir)[stage]
    block = metrics[PROTOCOL]
    figures = {k: block.get(k) for k in FIGURES}
    own = metrics["reward"]["total"]
    figures.update(reward=own, reward_own=own, valid_rate=metrics["valid_rate"], stage=stage)
    figures.update(train_compute(run_dir / "metrics.jsonl"))
    rows = load_rows(run_dir / "eval" / stage / "per_sample.jsonl")
    if reward is not None and not reward.custom and rows:
        rescore(rows, reward)
        figures["reward"] = statistics.fmean(r["total"] for r in rows.values())
    return figures, rows


def load_rows(path: Path) -> dict[str, dict]:
    """An evaluation's per-scene rows by scene id; a row without a needed key is an error."""
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise ReportError(f"{path}: cannot read the evaluation's rows ({exc.strerror})") from None
    rows = {}
    for number, line in enumerate(lines, 1):
        row = _json_line(path, number, line)
        missing = [k for k in ROW_KEYS if k not in row]
        if missing:
            raise ReportError(f"{path}: row {number}: missing key '{missing[0]}'")
        if row["valid"] and (row["l2"] is None or len(row["l2"]) != NUM_WAYPOINTS):
            raise ReportError(f"{path}: row {number}: 'l2' of a valid answer is not {NUM_WAYPOINTS} errors")
        rows[row["id"]] = row
    return rows


def _json_line(path: Path, number: int, line: str) -> dict:
    try:
        row = json.loads(line)
    except ValueError:
        raise ReportError(f"{path}: row {number}: not JSON") from None
    if not isinstance(row, dict):
        raise ReportError(f"{path}: row {number}: not a JSON object")
    return row


def rescore(rows: dict[str, dict], reward: RewardConfig) -> None:
    """Each row's ``total`` under ``reward``, from the unweighted terms it records."""
    ordered = list(rows.values())
    terms = {name: np.array([r[name] for r in ordered], dtype=np.float64) for name in TERMS}
    valid = np.array([r["valid"] for r in ordered], dtype=bool)
    fmt = np.array([r["format"] for r in ordered], dtype=np.float64)
    totals, _, _ = combine_terms(terms, valid, fmt, reward)
    for row, total in zip(ordered, totals.tolist(), strict=True):
        row["total"] = total


def step_records(metrics_path: Path) -> dict[int, dict]:
    """A run's metrics.jsonl rows by step, each step's keys merged in file order (a step
    logged twice, re-run after an interruption, keeps its last values)."""
    steps: dict[int, dict] = {}
    if not metrics_path.exists():
        return steps
    for number, line in enumerate(metrics_path.read_text().splitlines(), 1):
        row = _json_line(metrics_path, number, line)
        if "step" not in row:
            raise ReportError(f"{metrics_path}: row {number}: missing key 'step'")
        steps.setdefault(row["step"], {}).update(row)
    return dict(sorted(steps.items()))


def train_compute(metrics_path: Path) -> dict[str, float]:
    """The run's own training cost: step seconds and tokens summed over its steps.

    A sweep run trains one stage, so its step numbers are unique; a step logged
    twice (re-run after an interruption) counts once, as its last record.
    """
    return steps_compute(step_records(metrics_path))


def steps_compute(records: Mapping[int, dict]) -> dict[str, float]:
    """``train_compute`` of a run's step records (``step_records``), already read."""
    steps = [r for r in records.values() if STEP_TIME in r]
    seconds = sum(r[STEP_TIME] for r in steps)
    tokens = sum(r[STEP_TIME] * r.get(PERF_TOKENS_PER_S, 0.0) for r in steps)
    return {"train_steps": len(steps), "train_s": seconds, "train_tokens": tokens}


def convergence(run_dir: Path, stage: str) -> dict[str, Any]:
    """Whether a run's stage had converged: the trend of its training loss (and, for GRPO,
    of its sampled reward) over its last ``TAIL_STEPS`` steps, and its held-out stp3 L2
    avg at each evaluation it logged, with the training seconds spent by then. For GRPO
    also how much signal its groups carried: the fraction of groups whose G rewards were
    all equal (advantage 0) and the policy's per-token entropy, likewise."""
    steps = step_records(run_dir / "metrics.jsonl")
    out: dict[str, Any] = {"stage": stage, "tail_steps": TAIL_STEPS}
    tracked = {"train_loss": STAGE_LOSS.get(stage)}
    if stage == "grpo":
        tracked["train_reward"] = keys.reward_mean("total")
        tracked["zero_spread_groups"] = keys.REWARD_FRAC_ZERO_STD
        tracked["entropy"] = keys.ACTOR_ENTROPY
    for name, key in tracked.items():
        logged = [(s, r[key]) for s, r in steps.items() if key and key in r]
        last = logged[-1][0] if logged else 0
        tail = [(s, v) for s, v in logged if s > last - TAIL_STEPS]
        out[name] = {"key": key, **stats.trend([s for s, _ in tail], [v for _, v in tail])}
    out["evals"] = held_out_curve(steps)
    return out


def held_out_curve(steps: Mapping[int, dict]) -> list[dict[str, float | None]]:
    """Held-out stp3 L2 avg (None: no valid answer) and valid rate at each logged
    evaluation, with the step seconds up to it."""
    curve, seconds = [], 0.0
    for step, row in steps.items():
        seconds += row.get(STEP_TIME, 0.0)
        if EVAL_VALID in row:
            curve.append({"step": step, "train_s": seconds, "l2_avg": row.get(EVAL_L2), "valid_rate": row[EVAL_VALID]})
    return curve


def end_point(run_dir: Path) -> dict[str, Any]:
    """Where a run ended: its training seconds and its last evaluation's stp3 L2 avg (the
    point a variant started from it begins at), with its held-out curve up to there."""
    l2 = _summary(run_dir)[last_stage(run_dir)][PROTOCOL].get("l2_avg")
    steps = step_records(run_dir / "metrics.jsonl")
    return {
        "run_dir": str(run_dir), "train_s": steps_compute(steps)["train_s"], "l2_avg": l2,
        "evals": held_out_curve(steps),
    }  # fmt: skip


def scene_figures(row: dict) -> dict[str, float]:
    """One valid scene's stp3 figures: L2 at 1/2/3 s and their average (m), and its
    collision average (percent of its six waypoints, stp3-weighted)."""
    out = l2_by_protocol(np.asarray(row["l2"], dtype=np.float64), PROTOCOL)
    flags = np.asarray(row["collision"], dtype=np.float64) * 100.0
    out["collision_avg"] = collision_by_protocol(flags, PROTOCOL)["collision_avg"]
    return out


def paired(rows: dict[str, dict], base: dict[str, dict], where: str = "") -> dict[str, list[float]]:
    """Per-scene differences to the baseline's rows: ``reward`` over every scene, each of
    ``FIGURES`` over the scenes both answer validly."""
    if rows.keys() != base.keys():
        raise ReportError(f"{where}: evaluated on other scenes than the baseline")
    out: dict[str, list[float]] = {"reward": [rows[i]["total"] - base[i]["total"] for i in rows]}
    for key in FIGURES:
        out[key] = []
    for i in rows:
        if rows[i]["valid"] and base[i]["valid"]:
            ours, theirs = scene_figures(rows[i]), scene_figures(base[i])
            for key in FIGURES:
                out[key].append(ours[key] - theirs[key])
    return out


def build_report(sweep: Sweep, out: Path) -> dict[str, Any]:
    """Figures per variant (mean over seeds, and the seed spread) with paired differences."""
    report: dict[str, Any] = {
        "sweep": sweep.name, "baseline": sweep.baseline, "seeds": sweep.seeds,
        "paired_on": {"quantity": f"per-scene {PROTOCOL} L2 avg", "waypoint_weights": stp3_weights()},
        "alpha": stats.ALPHA, "correction": "holm", "paper": sweep.paper,
    }  # fmt: skip
    yardstick = sweep.config(sweep.run_of(sweep.baseline, sweep.seeds[0])).reward
    report["reward_weights"] = dict(yardstick.weights)
    base_rows = {
        seed: run_figures(Path(sweep.run_of(sweep.baseline, seed).output_dir), yardstick)[1]
        for seed in sweep.seeds
    }
    report["variants"] = {
        name: _variant(sweep, name, base_rows, yardstick) for name in sweep.variants
    }
    report["contrasts"] = {name: _contrast(sweep, a, b) for name, (a, b) in sweep.contrasts.items()}
    report["runs"] = sorted({r["run_dir"] for v in report["variants"].values() for r in v["per_seed"]})
    _agreement(report, sweep)
    return report


def _variant(sweep: Sweep, name: str, base_rows: dict[int, dict], yardstick: RewardConfig) -> dict[str, Any]:
    """One variant's figures, runs and paired differences over the seeds it ran at."""
    variant = sweep.variants[name]
    per_seed, by_seed = [], {q: [] for q in ("reward", *FIGURES)}
    for seed in sweep.seeds_of(name):
        run_dir = Path(sweep.run_of(name, seed).output_dir)
        figures, rows = run_figures(run_dir, yardstick)
        figures.update(seed=seed, run_dir=str(run_dir), convergence=convergence(run_dir, figures["stage"]))
        if variant.start:
            figures["start_point"] = end_point(Path(sweep.shared_run(variant.start, seed).output_dir))
        per_seed.append(figures)
        for quantity, diffs in paired(rows, base_rows[seed], str(run_dir)).items():
            by_seed[quantity].append({"seed": seed, **stats.within_seed(diffs)})
    vs = {q: stats.across_seeds(s) for q, s in by_seed.items()}
    return {
        "group": variant.group,
        "paper_l2": variant.paper_l2,
        "start": variant.start,
        "seeds": sweep.seeds_of(name),
        "figures": _over_seeds(per_seed),
        "per_seed": per_seed,
        "vs_baseline": {
            "reward": vs["reward"],
            "l2_m": vs["l2_avg"],
            "l2_by_horizon": {k: vs[k] for k in HORIZON_FIGURES},
            "collision_pct": vs["collision_avg"],
        },
    }


def _contrast(sweep: Sweep, a: str, b: str) -> dict[str, Any]:
    """Variant ``a``'s per-scene stp3 L2 avg minus ``b``'s, paired within each seed, then
    over the seeds both ran at as a variant's difference to the baseline is."""
    by_seed = []
    b_seeds = set(sweep.seeds_of(b))
    for seed in (s for s in sweep.seeds_of(a) if s in b_seeds):
        ours, theirs = (Path(sweep.run_of(n, seed).output_dir) for n in (a, b))
        diffs = paired(run_figures(ours)[1], run_figures(theirs)[1], f"{ours} against {theirs}")
        by_seed.append({"seed": seed, **stats.within_seed(diffs["l2_avg"])})
    return {"a": a, "b": b, "seeds": [s["seed"] for s in by_seed], "l2_m": stats.across_seeds(by_seed)}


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

    The family is every L2 comparison with a p-value: each variant's difference to the
    baseline and each contrast; each is ``significant`` when its Holm-adjusted p is below
    ``ALPHA``. ``agrees`` is "yes" or "no" only for a significant difference, "n.s." else.
    """
    variants = report["variants"]
    stats_of = {("variant", n): v["vs_baseline"]["l2_m"] for n, v in variants.items() if n != sweep.baseline}
    stats_of.update({("contrast", n): c["l2_m"] for n, c in report["contrasts"].items()})
    tested = {key: s["p"] for key, s in stats_of.items() if s["p"] is not None}
    adjusted = stats.holm(tested)
    report["comparisons"] = len(tested)
    for key, stat in stats_of.items():
        stat["p_holm"] = adjusted.get(key)
    for contrast in report["contrasts"].values():
        contrast["significant"] = significant(contrast["l2_m"])
    base = variants[sweep.baseline]["paper_l2"]
    for name, v in variants.items():
        stat = v["vs_baseline"]["l2_m"]
        v["significant"] = None if name == sweep.baseline else significant(stat)
        if name == sweep.baseline or base is None or v["paper_l2"] is None or stat["mean"] is None:
            v["paper_direction"] = v["agrees"] = None
            continue
        theirs, ours = v["paper_l2"] - base, stat["mean"]
        v["paper_direction"] = arrow(theirs)
        if not v["significant"]:
            v["agrees"] = "n.s."
        else:
            v["agrees"] = "yes" if theirs * ours > 0 else "no"


def significant(stat: dict) -> bool:
    """A paired difference whose Holm-adjusted p-value is below ``ALPHA``."""
    return stat.get("p_holm") is not None and stat["p_holm"] < stats.ALPHA


def arrow(delta: float) -> str:
    return "↑" if delta > 0 else "↓" if delta < 0 else "="


def header(report: dict[str, Any]) -> str:
    """What the table's differences are and how many seeds and comparisons stand behind them."""
    weights = "/".join(f"{w:.3f}" for w in report["paired_on"]["waypoint_weights"])
    seeds = report["seeds"]
    if len(seeds) == 1:
        noise = (
            f"**One seed only** (seed {seeds[0]}): ± is the standard error over the paired "
            "scenes, the evaluation's noise; training noise between seeds is not in it."
        )
    else:
        noise = (
            f"**{len(seeds)} seeds** ({', '.join(map(str, seeds))}): Δ is the mean of the "
            "seeds' paired means, ± their standard error, CI a t interval with "
            f"{len(seeds) - 1} degrees of freedom; robust: every seed beyond two of its own "
            "per-scene standard errors, all of one sign."
        )
        fewer = sum(len(_seeds(report, v)) < len(seeds) for v in report["variants"].values())
        if fewer:
            noise += (
                f" {fewer} variants ran at fewer seeds (the seeds column): each is paired at "
                "its own seeds, and one at a single seed has ± and p over scenes, the "
                "evaluation's noise only, so its call can be overconfident."
            )
    level = int(round(100 * (1 - report["alpha"])))
    return (
        f"Paired with `{report['baseline']}` on the same held-out scenes. Δ L2 is the paired "
        f"difference of each scene's stp3 L2 avg (m; ↑ is worse): the waypoint errors at "
        f"0.5 ... 3 s weighted {weights}, as in `r2dist.driving.metrics`' stp3 protocol, over "
        "the scenes both runs answer validly; Δ collision likewise (percentage points). "
        f"{noise} CI: {level} %. The report makes {report['comparisons']} comparisons of L2; "
        f"p (Holm) is each one's p-value under Holm's correction over them, and \"ours\" and "
        f"\"agrees\" count a difference only when it is below {report['alpha']}."
        f"{_paper_note(report.get('paper'))}\n"
    )


def _paper_note(paper: Mapping[str, Any] | None) -> str:
    """What the paper L2 column is: another model, data set and protocol, so only its
    direction (its row against its baseline) is compared."""
    if not paper:
        return ""
    what = ", ".join(f"{paper[k]}" for k in ("model", "data", "metric") if k in paper)
    protocol = f", its `{paper['protocol']}` protocol" if "protocol" in paper else ""
    return f" Paper L2 is the paper's table ({what}{protocol}): compare its direction, not its value."


def markdown(report: dict[str, Any]) -> str:
    """The header, the table (figures, paired differences, the paper's L2 and direction)
    and each run's convergence."""
    several = len(report["seeds"]) > 1
    head = (
        "| variant | group |" + (" seeds |" if several else "") + " L2 1 s | L2 2 s | L2 3 s | L2 avg |"
        + (" L2 avg seed s.d. |" if several else "")
        + " collision avg | reward (baseline's) | Δ reward (± s.e.) | Δ L2 m (± s.e.) | CI |"
        " p (Holm) | ours |" + (" Δ L2 m per seed (± s.e.) | robust |" if several else "")
        + " Δ collision (± s.e.) | paper L2 | paper | agrees | steps | train s |"
    )
    lines = [header(report), head, "|" + "---|" * head.count(" |")]
    for name, v in report["variants"].items():
        lines.append("| " + " | ".join(_cells(report, name, v, several)) + " |")
    return "\n".join(lines) + "\n\n" + contrast_table(report) + convergence_table(report)


def contrast_table(report: dict[str, Any]) -> str:
    """The contrasts the sweep file names: a's stp3 L2 avg minus b's, paired per seed."""
    if not report["contrasts"]:
        return ""
    lines = [
        "Contrasts (a − b, paired on the same scenes and seed; ↓: a is better):\n",
        "| contrast | a | b | Δ L2 m (± s.e.) | CI | p (Holm) | a vs b | per seed (± s.e.) | robust |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, c in report["contrasts"].items():
        l2 = c["l2_m"]
        call, robust = call_cell(l2, c["significant"]), robust_cell(l2)
        per_seed = " / ".join(pm_cell(s) for s in l2["per_seed"])
        lines.append(
            f"| {name} | {c['a']} | {c['b']} | {pm_cell(l2)} | {_ci(l2)} | {num_cell(l2.get('p_holm'), '.3g')} | "
            f"{call} | {per_seed} | {robust} |"
        )
    return "\n".join(lines) + "\n\n"


def _cells(report: dict[str, Any], name: str, v: dict, several: bool) -> list[str]:
    f, d = v["figures"], v["vs_baseline"]
    l2 = d["l2_m"]
    baseline = name == report["baseline"]
    ours = "" if baseline else call_cell(l2, v["significant"])
    robust = "" if baseline else robust_cell(l2)
    return [
        name, v["group"], *([str(len(_seeds(report, v)))] if several else []),
        *(num_cell(f[k]) for k in ("l2_1s", "l2_2s", "l2_3s", "l2_avg")),
        *([num_cell(f.get("l2_avg_seed_std"))] if several else []),
        num_cell(f["collision_avg"], ".2f"), num_cell(f["reward"]),
        pm_cell(d["reward"]), pm_cell(l2), _ci(l2), "" if baseline else num_cell(l2.get("p_holm"), ".3g"), ours,
        *([" / ".join(pm_cell(x) for x in l2.get("per_seed", [])), robust] if several else []),
        pm_cell(d["collision_pct"], ".2f"),
        num_cell(v["paper_l2"], ".2f"), v["paper_direction"] or "", v["agrees"] or "",
        num_cell(f["train_steps"], ".0f"), num_cell(f["train_s"], ".0f"),
    ]  # fmt: skip


def _seeds(report: dict[str, Any], v: dict) -> list[int]:
    """The seeds a variant ran at (a report written before per-variant seeds: all)."""
    return v.get("seeds", report["seeds"])


def convergence_table(report: dict[str, Any]) -> str:
    """One row per run: its training-loss trend over the last steps and its held-out L2
    at each evaluation (step: metres), so a reader sees whether the stage had converged."""
    lines = [
        f"Convergence of each run: training loss over its last {TAIL_STEPS} steps (mean, "
        "slope per step), GRPO's sampled reward likewise, the mean share of GRPO's groups "
        "whose G rewards were all equal (no signal) and its per-token entropy over the same "
        "steps, and the held-out stp3 L2 avg at each evaluation it logged (step: m; – where "
        "no answer was valid).\n",
        "| variant | seed | stage | loss mean | loss slope / step | reward mean | reward slope / step "
        "| groups without spread | entropy | held-out L2 avg |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, v in report["variants"].items():
        for run in v["per_seed"]:
            c = run["convergence"]
            loss, reward = c["train_loss"], c.get("train_reward", {})
            evals = "; ".join(f"{e['step']}: {num_cell(e['l2_avg'])}" for e in c["evals"]) or "–"
            flat, entropy = c.get("zero_spread_groups", {}).get("mean"), c.get("entropy", {}).get("mean")
            lines.append(
                f"| {name} | {run['seed']} | {c['stage']} | {num_cell(loss['mean'])} | "
                f"{num_cell(loss['slope_per_step'], '.2e')} | {num_cell(reward.get('mean'))} | "
                f"{num_cell(reward.get('slope_per_step'), '.2e')} | "
                f"{share_cell(flat)} | {num_cell(entropy, '.4f')} | {evals} |"
            )
    return "\n".join(lines) + "\n"


def num_cell(value: float | None, spec: str = ".3f") -> str:
    """A table cell: the value, or a dash where there is none (also tools/render_figures.py)."""
    return "–" if value is None else format(value, spec)


def share_cell(value: float | None) -> str:
    """A share (0..1) as a whole percentage, or a dash (also tools/render_figures.py)."""
    return "–" if value is None else f"{value * 100:.0f} %"


def call_cell(stat: dict, significant: bool | None) -> str:
    """The "ours" cell: a significant difference's direction, ≈ for one within the noise,
    blank where nothing was paired (also tools/render_figures.py)."""
    if stat["mean"] is None:
        return ""
    return arrow(stat["mean"]) if significant else "≈"


def robust_cell(stat: dict) -> str:
    """The "robust" cell: "yes"/"no" over several seeds, blank for one seed (also
    tools/render_figures.py)."""
    robust = stat.get("robust")
    return "" if robust is None else "yes" if robust else "no"


def pm_cell(stat: dict, spec: str = ".3f") -> str:
    """``{"mean", "se"}`` as ``+0.029 ± 0.012`` (a dash where there is no mean)."""
    if stat["mean"] is None:
        return "–"
    se = "" if stat["se"] is None else f" ± {stat['se']:{spec}}"
    return f"{stat['mean']:+{spec}}{se}"


def _ci(stat: dict) -> str:
    return "–" if stat.get("ci") is None else f"[{stat['ci'][0]:+.3f}, {stat['ci'][1]:+.3f}]"


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _groups(report: dict[str, Any]) -> dict[str, list[str]]:
    groups: dict[str, list[str]] = {}
    for name, v in report["variants"].items():
        if v["group"]:
            groups.setdefault(v["group"], []).append(name)
    return groups


def plots(report: dict[str, Any], out: Path) -> list[Path]:
    """One figure per group: each variant's paired L2 difference with its error bar."""
    plt = _pyplot()
    written = []
    for group, names in _groups(report).items():
        names = [n for n in names if n != report["baseline"]]
        if not names:
            continue
        stats_ = [report["variants"][n]["vs_baseline"]["l2_m"] for n in names]
        fig, ax = plt.subplots(figsize=(1.2 + 0.9 * len(names), 3.2))
        ax.bar(names, [s["mean"] or 0.0 for s in stats_], yerr=[s["se"] or 0.0 for s in stats_], capsize=4)
        for i, stat in enumerate(stats_):
            if stat["mean"] is None:  # no scene answered validly by both runs
                ax.text(i, 0.0, "no valid\nanswers", ha="center", va="bottom", fontsize=8)
        ax.axhline(0.0, color="black", linewidth=0.8)
        ax.set_ylabel(f"Δ stp3 L2 avg vs {report['baseline']} (m)")
        ax.set_title(group)
        ax.tick_params(axis="x", rotation=30)
        fig.tight_layout()
        path = out / f"ablation_{group}.png"
        fig.savefig(path, dpi=120)
        plt.close(fig)
        written.append(path)
    return written


Curve = Sequence[tuple[float, float]]  # (training seconds, held-out stp3 L2 avg)


def plot_curves(curves: Mapping[str, Sequence[Curve]], path: Path, title: str = "") -> Path:
    """Held-out L2 against training seconds: one colour per arm, one line per seed."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    for colour, (arm, seeds) in enumerate(curves.items()):
        for i, curve in enumerate(seeds):
            xs, ys = zip(*curve, strict=True) if curve else ((), ())
            ax.plot(xs, ys, marker="o", color=f"C{colour % 10}", label=arm if i == 0 else None)
    ax.set_xlabel("training seconds (steps' own time, from the start model)")
    ax.set_ylabel("held-out stp3 L2 avg (m)")
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def arm_curve(run: dict[str, Any]) -> list[tuple[float, float]]:
    """A run's (seconds, L2) points on the clock of its lineage: a run started from a shared
    run follows that run's held-out curve to its end (its seconds and final held-out L2),
    so a plot shows whether the start had flattened before the arm began."""
    start = run.get("start_point")
    offset = start["train_s"] if start else 0.0
    points = [(e["train_s"], e["l2_avg"]) for e in start.get("evals", [])] if start else []
    points += [(offset, start["l2_avg"])] if start else []
    points += [(offset + e["train_s"], e["l2_avg"]) for e in run["convergence"]["evals"]]
    kept = [(x, y) for x, y in points if y is not None]
    return [p for i, p in enumerate(kept) if i == 0 or p != kept[i - 1]]


def convergence_plots(report: dict[str, Any], out: Path) -> list[Path]:
    """One plot per group: held-out L2 against training seconds of its variants' runs."""
    written = []
    for group, names in _groups(report).items():
        curves = {n: [arm_curve(run) for run in report["variants"][n]["per_seed"]] for n in names}
        written.append(plot_curves(curves, out / f"convergence_{group}.png", group))
    return written


def write_report(sweep: Sweep, out: Path) -> dict[str, Any]:
    report = build_report(sweep, out)
    (out / "report.json").write_text(json.dumps(report, indent=1))
    (out / "report.md").write_text(markdown(report))
    report["plots"] = [str(p) for p in (*plots(report, out), *convergence_plots(report, out))]
    return report
