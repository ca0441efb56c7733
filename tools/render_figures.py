"""Render the docs' figure blocks from their result files in docs/results/.

    python tools/render_figures.py            # rewrite every block in README.md and docs/*.md
    python tools/render_figures.py --check    # exit 1 naming each block that differs

A block is the text between ``<!-- figures:NAME -->`` and ``<!-- /figures:NAME -->``;
``RENDERERS[NAME]`` names its result file and the function that turns that file
into the block's text, so a quoted figure is never typed by hand
(``tests/test_figures.py`` re-renders every block and compares).
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))  # fault_matrix, when imported as a file

import fault_matrix  # noqa: E402

from r2dist import results  # noqa: E402
from r2dist.sweep.report import arrow, call_cell, num_cell, pm_cell, robust_cell, share_cell  # noqa: E402
from r2dist.sweep.report import markdown as sweep_table  # noqa: E402

REPO = results.REPO
DOCS = ("README.md", "docs/*.md", "cluster/README.md")
BLOCK = re.compile(r"(<!-- figures:([\w.-]+) -->\n)(.*?)(<!-- /figures:\2 -->)", re.DOTALL)


def provenance(doc: dict[str, Any]) -> str:
    """Where a block's figures come from: the command, commit, date and machine."""
    m = doc["machine"]
    parts = [f"{m['cores']} cores" if "cores" in m else None, m.get("cpu"), m.get("system")]
    if "python" in m:
        parts.append(f"Python {m['python']}")
    parts += [f"{k} {v}" for k, v in m.get("packages", {}).items()]
    where = ", ".join(p for p in parts if p)
    return f"Measured by `{doc['command']}` at {doc['commit']} on {doc['date']} ({where})"


def _pm(pair: list[float], digits: int = 3) -> str:
    """``[mean, s.e.]`` as ``+0.029 ± 0.012`` (a minus sign for negatives)."""
    mean, se = pair
    if mean is None or se is None:  # no scene to pair, or only one
        return "–"
    return f"{mean:+.{digits}f} ± {se:.{digits}f}".replace("-", "−")


def local_run(doc: dict[str, Any]) -> str:
    """The README's local-run table: per stage, valid answers, `stp3` L2, collision, reward."""
    f = doc["figures"]
    wall = round(f["wall_s"])
    head = (
        f"{provenance(doc)}: {wall // 60} min {wall % 60} s wall, peak RSS "
        f"{f['peak_rss_gb']:.1f} GB, GRPO step median {f['grpo_step_median_s']:.2f} s; "
        f"the result file is [docs/results/local_run.json](docs/results/local_run.json)."
    )
    rows = [
        "| stage | valid answers | L2 1 s | L2 2 s | L2 3 s | L2 avg | collision avg | mean reward |",
        "|---|---|---|---|---|---|---|---|",
    ]
    names = {"base": "base (untrained)", "sft": "SFT", "grpo": "GRPO"}
    for stage in ("base", "sft", "grpo"):
        s = f["stages"][stage]
        l2, col = s["stp3"], s["stp3"]["collision_avg"]
        rows.append(
            f"| {names[stage]} | {s['valid_rate'] * 100:.0f} % | {num_cell(l2['l2_1s'])} | {num_cell(l2['l2_2s'])} "
            f"| {num_cell(l2['l2_3s'])} | {num_cell(l2['l2_avg'])} "
            f"| {'–' if col is None else format(col, '.2f') + ' %'} | {s['reward']['total']:.3f} |"
        )
    sft, grpo = f["stages"]["sft"]["reward"], f["stages"]["grpo"]["reward"]
    paired = f["paired_grpo_minus_sft"]
    tail = (
        f"GRPO − SFT paired scene by scene: {_pm(paired['reward'])} (s.e.) in reward over every "
        f"held-out scene, {_pm(paired['l2_avg_m'])} m in `stp3` L2 avg over the "
        f"{paired['n_both_valid']} both answer validly; mean `r_acc` {num_cell(sft['r_acc'])} → {num_cell(grpo['r_acc'])}, "
        f"mean position penalty {num_cell(sft['pos'], '.2f')} → {num_cell(grpo['pos'], '.2f')}."
    )
    return "\n".join([head, "", *rows, "", tail]) + "\n"


def sweep(doc: dict[str, Any]) -> str:
    """docs/ablations.md's table: the sweep report's own (``r2dist.sweep.report.markdown``)."""
    report = doc["figures"]
    return f"{provenance(doc)}{trained(report)}.\n\n{sweep_table(report)}"


def sweep_summary(doc: dict[str, Any]) -> str:
    """The README's short sweep table: each variant's stp3 L2 avg, its paired difference to
    the baseline over the seeds it ran at, the calls, and the paper's L2 beside it."""
    report = doc["figures"]
    source = "[docs/results/paper_small.json](docs/results/paper_small.json)"
    rows = [
        f"{provenance(doc)}{trained(report)}; the result file is {source}.",
        "",
        f"| variant | seeds | stp3 L2 avg (m) | Δ L2 vs `{report['baseline']}` (± s.e.) | p (Holm) | ours "
        "| robust | paper L2 (its protocol) | agrees | train s |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, v in report["variants"].items():
        l2 = v["vs_baseline"]["l2_m"]
        baseline = name == report["baseline"]
        if baseline:
            delta, p, ours, robust = "baseline", "", "", ""
        else:
            delta, p = pm_cell(l2), num_cell(l2.get("p_holm"), ".3g")
            ours, robust = call_cell(l2, v["significant"]), robust_cell(l2)
        rows.append(
            f"| {name} | {len(v['seeds'])} | {num_cell(v['figures']['l2_avg'])} | {delta} | {p} | {ours} "
            f"| {robust} | {num_cell(v['paper_l2'], '.2f')} | {v['agrees'] or ''} "
            f"| {num_cell(v['figures']['train_s'], '.0f')} |"
        )
    return "\n".join(rows) + "\n"


def sweep_agreement(doc: dict[str, Any]) -> str:
    """Which of the sweep's variants reproduce the paper's direction: beyond noise (Holm)
    and the same way, beyond noise the other way, and within noise, with each one's seeds.
    Three seeds give a t test 2 degrees of freedom, so a consistent effect can miss Holm's
    bar: a variant within the noise whose every seed agrees (robust) says which way."""
    report = doc["figures"]
    by_call: dict[str, list[str]] = {"yes": [], "no": [], "n.s.": []}
    for name, v in report["variants"].items():
        if v["agrees"] not in by_call:
            continue
        seeds, l2 = len(v["seeds"]), v["vs_baseline"]["l2_m"]
        note = f"{seeds} seed{'s' if seeds > 1 else ''}"
        if v["agrees"] == "n.s." and l2.get("robust"):
            way = "as" if arrow(l2["mean"]) == v["paper_direction"] else "against"
            note += f", robust {arrow(l2['mean'])}: {way} the paper"
        by_call[v["agrees"]].append(f"`{name}` ({note})")
    said = {
        "yes": "beyond the noise (Holm) and in the paper's direction",
        "no": "beyond the noise (Holm) against the paper's direction",
        "n.s.": "within the noise after Holm",
    }
    lines = [f"- {said[k]}: {', '.join(names) if names else 'none'}" for k, names in by_call.items()]
    total = sum(map(len, by_call.values()))
    return f"Of the {total} variants with a paper figure, against `{report['baseline']}`:\n" + "\n".join(lines) + "\n"


def local_seeds(doc: dict[str, Any]) -> str:
    """The README's sentence on the local recipe's seed noise: its SFT and SFT + GRPO
    stages at each seed of the sweep, on the sweep's held-out scenes."""
    v = doc["figures"]["variants"]

    def spread(name: str) -> str:
        f = v[name]["figures"]
        per_seed = ", ".join(f"{r['l2_avg']:.3f}" for r in v[name]["per_seed"])
        return f"{f['l2_avg']:.3f} m (seed s.d. {f['l2_avg_seed_std']:.3f}; {per_seed})"

    seeds = ", ".join(map(str, v["sft_grpo"]["seeds"]))
    return (
        f"`paper_small` (docs/results/paper_small.json) runs this recipe at seeds {seeds} on "
        f"its held-out scenes: stp3 L2 avg after SFT {spread('sft_only')}, after SFT + GRPO "
        f"{spread('sft_grpo')}.\n"
    )


def fault_matrix_prose(doc: dict[str, Any]) -> str:
    """docs/ray.md's sentences under the fault matrix: the rollout and reward cells' range
    of extra seconds, and the two learner cells it names."""
    cells = {c["name"]: c for c in doc["figures"]["cells"]}
    actor = [c["extra_s"] for c in cells.values() if c["worker"] != "learner"]
    return (
        f"A rollout or reward kill costs the restart of one actor and its re-sync, "
        f"{min(actor):.1f}–{max(actor):.1f} s inside the step it hits, and no step. The learner "
        f"figures are whole runs on a {doc['machine']['cores']}-core machine that another job "
        f"shared: they include every actor's start-up twice (the "
        f"+{cells['learner_sync']['extra_s']:.1f} s of the learner-sync cell; the update cell, on "
        f"a quieter machine, +{cells['learner_update']['extra_s']:.1f} s).\n"
    )


def sweep_compute(doc: dict[str, Any]) -> str:
    """docs/ablations.md's sentence on matched compute: SFT continued against SFT + GRPO,
    each run's own training seconds and tokens, as means over the seeds both ran at."""
    v = doc["figures"]["variants"]
    sft, grpo = v["sft_continued"]["figures"], v["sft_grpo"]["figures"]
    seeds = len(v["sft_grpo"]["seeds"])
    return (
        f"Measured (`docs/results/paper_small.json`, means over {seeds} seeds), the continuation's "
        f"{sft['train_steps']:,.0f} steps took {sft['train_s']:.0f} s against "
        f"{grpo['train_s']:.0f} s for the {grpo['train_steps']:.0f} GRPO steps "
        f"({sft['train_s'] / grpo['train_s']:.2f}x), on {sft['train_tokens'] / 1e6:.2f} M tokens "
        f"against {grpo['train_tokens'] / 1e6:.2f} M (the GRPO step's generation is token for "
        f"token slower than SFT's teacher-forced pass).\n"
    )


# NAME -> (result file relative to the repository, renderer)
def bench_sft(doc: dict[str, Any]) -> str:
    """The README's SFT-against-TRL figures: step medians, the ratio and its interval,
    tokens/s, peak RSS, what TRL's SFTTrainer supports for this model, and the speed-up
    over the baseline side when the run had one (``--baseline``)."""
    f = doc["figures"]
    lo, hi = f["ratio_ci95"]
    supports = ", ".join(f"{k.replace('_', '-')} {'yes' if v else 'no'}" for k, v in f["trl_supports"].items())
    before = "baseline" in f
    cols = ["r2dist", "TRL `SFTTrainer`", *([f"r2dist, `{' '.join(f['baseline'])}`"] if before else [])]

    def row(name: str, key: str, spec: str) -> str:
        cells = [f["r2dist_" + key], f["trl_" + key], *([f["baseline_" + key]] if before else [])]
        return f"| {name} | " + " | ".join(format(c, spec) for c in cells) + " |"

    micro = [f["micro_batch"]["r2dist"], f["micro_batch"]["trl"], *([f["baseline_micro_batch"]] if before else [])]
    lines = [
        f"{provenance(doc)}:",
        "",
        "| | " + " | ".join(cols) + " |",
        "|---" * (len(cols) + 1) + "|",
        row("step, median (s)", "step_s", ".3f"),
        row("response tokens/s", "response_tokens_per_s", ",.0f"),
        row("total tokens/s", "total_tokens_per_s", ",.0f"),
        row("peak RSS in a step (MiB)", "peak_rss_mib", ",.0f"),
        "| micro-batch (best of the trial) | " + " | ".join(map(str, micro)) + " |",
        "",
        f"Ratio r2dist / TRL {f['ratio']:.3f}, 95 % interval {lo:.3f}–{hi:.3f} over {f['pairs']} "
        f"pairs in {f['runs']} runs. TRL 1.20 with images: {supports}.",
    ]
    if before:
        blo, bhi = f["speedup_ci95"]
        lines.append(
            f"Speed-up over the baseline side (its step / r2dist's): {f['speedup']:.2f}x, "
            f"95 % interval {blo:.2f}–{bhi:.2f}."
        )
    return "\n".join(lines) + "\n"


def bench_grpo(doc: dict[str, Any]) -> str:
    """The README's GRPO-against-TRL figures: phases, the whole step, the ratio."""
    f = doc["figures"]
    lo, hi = f["ratio_ci95"]
    mine, theirs = f["r2dist_phases_s"], f["trl_phases_s"]
    rows = [
        f"{provenance(doc)}:",
        "",
        "| median (s) | r2dist | TRL `GRPOTrainer` |",
        "|---|---|---|",
        f"| generation | {mine['rollout']:.3f} | {theirs['rollout']:.3f} |",
        f"| reward + reference log-probs | {mine['reward'] + mine['ref']:.3f} | {theirs['score']:.3f} |",
        f"| update (forward, backward, AdamW) | {mine['update']:.3f} | {theirs['update']:.3f} |",
        f"| weight sync to rollout | {mine['sync']:.3f} | — |",
        f"| whole step | {f['r2dist_step_s']:.3f} | {f['trl_step_s']:.3f} |",
        f"| peak RSS in a step (MiB) | {f['r2dist_peak_rss_mib']:,.0f} | {f['trl_peak_rss_mib']:,.0f} |",
        "",
        f"Ratio r2dist / TRL {f['ratio']:.3f}, 95 % interval {lo:.3f}–{hi:.3f} over {f['pairs']} "
        f"pairs in {f['runs']} runs; micro-batch r2dist {f['micro_batch']['r2dist']}, TRL "
        f"{f['micro_batch']['trl']}.",
    ]
    return "\n".join(rows) + "\n"


def bench_grpo_scaling(doc: dict[str, Any]) -> str:
    """The README's GRPO scaling table: each point's step times, ratio and cost per sampled token."""
    f = doc["figures"]
    rows = [
        f"{provenance(doc)} ({f['runs']} runs x {f['steps']} timed pairs a point):",
        "",
        "| G | T | P | r2dist step (s) | TRL step (s) | r2dist / TRL (95 % interval) | r2dist µs / sampled token | TRL µs / sampled token | generation, r2dist / TRL (s) | step − generation, r2dist / TRL (s) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for p in f["points"]:
        lo, hi = p["ratio_ci95"]
        gen, trl_gen = p["r2dist_phases_s"]["rollout"], p["trl_phases_s"]["rollout"]
        rows.append(
            f"| {p['group']} | {p['tokens']} | {p['prompts']} | {p['r2dist_step_s']:.3f} | "
            f"{p['trl_step_s']:.3f} | {p['ratio']:.3f} ({lo:.3f}–{hi:.3f}) | "
            f"{p['r2dist_us_per_token']:.1f} | {p['trl_us_per_token']:.1f} | "
            f"{gen:.3f} / {trl_gen:.3f} | {p['r2dist_step_s'] - gen:.3f} / {p['trl_step_s'] - trl_gen:.3f} |"
        )
    return "\n".join(rows) + "\n"


def bench_overhead(doc: dict[str, Any]) -> str:
    """The README's Ray-overhead table: median seconds per phase under each runtime."""
    f = doc["figures"]
    rows = [
        f"{provenance(doc)}: the smoke recipe's GRPO step, {f['rounds']} x {f['steps']} steps "
        "per runtime, median seconds:",
        "",
        "| phase | local | ray | ray / local |",
        "|---|---|---|---|",
    ]
    for phase, local in f["local"].items():
        if phase == "steps":
            continue
        ray = f["ray"][phase]
        rows.append(f"| {phase} | {local:.3f} | {ray:.3f} | {ray / local:.2f} |")
    return "\n".join(rows) + f"\n\nThe whole step: ray / local = {f['ray_vs_local']:.2f}.\n"


def bench_async(doc: dict[str, Any]) -> str:
    """The README's asynchronous speed-up: median seconds per phase at k = 0 and k = 1."""
    speed = doc["figures"]["speed"]
    k0, k1 = speed["k0"], speed["k1"]
    rows = [
        f"{provenance(doc)}: the local recipe's GRPO stage under `runtime=ray`, "
        f"{k0['steps']} steps per k, medians:",
        "",
        "| | k = 0 | k = 1 |",
        "|---|---|---|",
    ]
    for key in ("step", "rollout", "learner_waits_for_rollout", "ref", "update", "sync"):
        rows.append(f"| {key} (s) | {k0[key]:.3f} | {k1[key]:.3f} |")
    rows.append(f"| response tokens/s | {k0['tokens_per_s']:,.0f} | {k1['tokens_per_s']:,.0f} |")
    rounds = ", ".join(f"{r:.2f}" for r in speed["speedup_per_round"])
    return "\n".join(rows) + f"\n\nSpeed-up (k = 0 step / k = 1 step): {speed['speedup']:.2f}x (per round: {rounds}).\n"


def sft_precision(doc: dict[str, Any]) -> str:
    """A two-variant sweep's paired comparison: each variant's held-out stp3 L2 avg and
    training seconds, the other variant's Δ against the baseline over seeds and per seed."""
    f = doc["figures"]
    base = f["baseline"]
    rows = [
        f"{provenance(doc)}; {len(f['seeds'])} seeds, paired with `{base}` on the same 1,000 held-out scenes:",
        "",
        "| variant | stp3 L2 avg (m) | seed s.d. | Δ L2 avg (m, ± s.e. over seeds) | 95 % t interval | per seed (± s.e. over scenes) | training s |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, v in f["variants"].items():
        figs, vs = v["figures"], v["vs_baseline"]["l2_m"]
        train_s = sum(r["train_s"] for r in v["per_seed"]) / len(v["per_seed"])
        if name == base:
            delta = interval = per_seed = "—"
        else:
            delta, interval = pm_cell(vs), f"{vs['ci'][0]:+.3f} to {vs['ci'][1]:+.3f}"
            per_seed = " / ".join(pm_cell(s) for s in vs["per_seed"])
        rows.append(
            f"| `{name}` | {figs['l2_avg']:.3f} | {figs['l2_avg_seed_std']:.3f} | {delta} | "
            f"{interval} | {per_seed} | {train_s:.0f} |"
        )
    return "\n".join(rows) + "\n"


def better_arms(report: dict[str, Any]) -> tuple[str, str]:
    """The GRPO arm (a contrast's a side) and the continued-SFT arm (its b side) with the
    lower mean stp3 L2 avg over seeds: the verdict pairs the better of each side."""
    sides = [{c[side] for c in report["contrasts"].values()} for side in ("a", "b")]
    return tuple(min(names, key=lambda n: report["variants"][n]["figures"]["l2_avg"]) for names in sides)


def verdict(report: dict[str, Any]) -> str:
    """The answer the sweep was built for, from the contrast of the better arms: a side
    wins only when every seed agrees beyond its own two s.e. (the report's "robust")."""
    rl, sft = better_arms(report)
    l2 = next(c for c in report["contrasts"].values() if (c["a"], c["b"]) == (rl, sft))["l2_m"]
    seeds = len(l2["per_seed"])
    if l2["robust"] and l2["mean"] < 0:
        answer = f"yes: `{rl}` beats `{sft}` at each of the {seeds} seeds"
    elif l2["robust"]:
        answer = f"no: `{sft}` beats `{rl}` at each of the {seeds} seeds"
    else:
        answer = f"not shown: the {seeds} seeds do not all agree beyond their own two s.e."
    return (
        f"Does GRPO beat continued SFT from the plateau model at matched step seconds? "
        f"**{answer}** (`{rl}` − `{sft}`: {pm_cell(l2)} m stp3 L2 avg over seeds, per seed "
        f"{' / '.join(pm_cell(s) for s in l2['per_seed'])}; the better arm of each side is "
        f"the one with the lower mean L2 in this same report)."
    )


def rl_vs_sft(doc: dict[str, Any]) -> str:
    """The README's RL-versus-SFT table: each arm against the plateau model, per seed and
    over seeds, its training seconds, and the verdict."""
    report = doc["figures"]
    source = "[docs/results/rl_vs_sft.json](docs/results/rl_vs_sft.json)"
    rows = [
        f"{provenance(doc)}{trained(report)}; {len(report['seeds'])} seeds, the result file is {source}.",
        "",
        f"| arm | stp3 L2 avg (m) | Δ vs `{report['baseline']}` (± s.e. over seeds) | per seed (± s.e. over scenes) | robust | steps | train s |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, v in report["variants"].items():
        f, l2 = v["figures"], v["vs_baseline"]["l2_m"]
        baseline = name == report["baseline"]
        per_seed = "—" if baseline else " / ".join(pm_cell(s) for s in l2["per_seed"])
        robust = "" if baseline else robust_cell(l2)
        rows.append(
            f"| `{name}` | {num_cell(f['l2_avg'])} | {'plateau model' if baseline else pm_cell(l2)} | "
            f"{per_seed} | {robust} | {num_cell(f['train_steps'], '.0f')} | {num_cell(f['train_s'], '.0f')} |"
        )
    return "\n".join([*rows, "", verdict(report), "", grpo_signal(report)]) + "\n"


def trained(report: dict[str, Any]) -> str:
    """The sweep's wall time and, when the report was written again later
    (``--report-only``), which commit trained its runs."""
    wall = report.get("wall_s")
    clock = f"in {wall / 60:.0f} min of wall time" if wall else ""
    if "trained_at" not in report:
        return f"; {clock}" if clock else ""
    return f"; every run trained at {report['trained_at']}" + (f", {clock}" if clock else "")


def grpo_signal(report: dict[str, Any]) -> str:
    """How much GRPO's groups could teach over each GRPO run's last steps: the range of
    the share of groups whose G rewards were all equal, and of the per-token entropy."""
    runs = [r["convergence"] for v in report["variants"].values() for r in v["per_seed"]]
    runs = [c for c in runs if c["stage"] == "grpo"]
    flat = [c["zero_spread_groups"]["mean"] for c in runs]
    entropy = [c["entropy"]["mean"] for c in runs]
    return (
        f"Over the last {runs[0]['tail_steps']} steps of its {len(runs)} GRPO runs, "
        f"{min(flat) * 100:.0f}–{max(flat) * 100:.0f} % of the groups had G rewards all equal "
        f"(advantage 0: nothing to learn), at a per-token entropy of "
        f"{min(entropy):.4f}–{max(entropy):.4f} nats."
    )


def levers(doc: dict[str, Any]) -> str:
    """The levers sweep at one seed: each GRPO setting's held-out L2, its paired Δ to the
    plateau model (over scenes: one seed shows the evaluation's noise only), and how much
    signal its groups carried."""
    report = doc["figures"]
    rows = [
        f"{provenance(doc)}{trained(report)}; seed {report['seeds'][0]}, the result file is "
        "[docs/results/rl_vs_sft_levers.json](docs/results/rl_vs_sft_levers.json).",
        "",
        f"| run | stp3 L2 avg (m) | Δ vs `{report['baseline']}` (± s.e. over scenes) | p (Holm) "
        "| groups without spread | entropy | train s |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, v in report["variants"].items():
        run, l2 = v["per_seed"][0]["convergence"], v["vs_baseline"]["l2_m"]
        baseline = name == report["baseline"]
        flat = run.get("zero_spread_groups", {}).get("mean")
        rows.append(
            f"| `{name}` | {num_cell(v['figures']['l2_avg'])} | {'plateau model' if baseline else pm_cell(l2)} "
            f"| {'' if baseline else num_cell(l2.get('p_holm'), '.3g')} "
            f"| {share_cell(flat)} "
            f"| {num_cell(run.get('entropy', {}).get('mean'), '.4f')} | {num_cell(v['figures']['train_s'], '.0f')} |"
        )
    return "\n".join(rows) + "\n"


RENDERERS: dict[str, tuple[str, Callable[[dict[str, Any]], str]]] = {
    "local_run": ("docs/results/local_run.json", local_run),
    "fault_matrix": ("docs/results/fault_matrix.json", fault_matrix.table),
    "fault_matrix_prose": ("docs/results/fault_matrix.json", fault_matrix_prose),
    "sweep": ("docs/results/paper_small.json", sweep),
    "sweep_summary": ("docs/results/paper_small.json", sweep_summary),
    "sweep_compute": ("docs/results/paper_small.json", sweep_compute),
    "sweep_agreement": ("docs/results/paper_small.json", sweep_agreement),
    "local_seeds": ("docs/results/paper_small.json", local_seeds),
    "rl_vs_sft": ("docs/results/rl_vs_sft.json", rl_vs_sft),
    "rl_vs_sft_report": ("docs/results/rl_vs_sft.json", sweep),
    "levers": ("docs/results/rl_vs_sft_levers.json", levers),
    "rl_without_sft": ("docs/results/rl_without_sft.json", sweep),
    "bench_sft": ("docs/results/bench_sft.json", bench_sft),
    "bench_grpo": ("docs/results/bench_grpo.json", bench_grpo),
    "sft_precision": ("docs/results/sft_precision.json", sft_precision),
    "sft_precision_bf16_head": ("docs/results/sft_precision_bf16_head.json", sft_precision),
    "bench_grpo_scaling": ("docs/results/bench_grpo_scaling.json", bench_grpo_scaling),
    "bench_overhead": ("docs/results/bench_overhead.json", bench_overhead),
    "bench_async": ("docs/results/bench_async.json", bench_async),
}


def doc_files() -> list[Path]:
    """The markdown files whose figure blocks are rendered."""
    return sorted({p for pattern in DOCS for p in REPO.glob(pattern)})


def render_text(text: str, where: str = "") -> str:
    """``text`` with every figure block rendered again from its result file."""

    def block(match: re.Match) -> str:
        name = match.group(2)
        if name not in RENDERERS:
            raise KeyError(f"{where}: figure block {name!r} has no renderer ({', '.join(RENDERERS)})")
        source, render = RENDERERS[name]
        return match.group(1) + render(results.load(REPO / source)) + match.group(4)

    return BLOCK.sub(block, text)


def blocks(text: str) -> dict[str, str]:
    """NAME -> the text between a block's markers."""
    return {m.group(2): m.group(3) for m in BLOCK.finditer(text)}


def stale() -> list[str]:
    """The files whose blocks differ from what their result files render."""
    return [
        str(p.relative_to(REPO))
        for p in doc_files()
        if render_text(p.read_text(), str(p)) != p.read_text()
    ]


def render_all() -> list[str]:
    """Rewrite every stale file; returns their names."""
    changed = stale()
    for name in changed:
        path = REPO / name
        path.write_text(render_text(path.read_text(), name))
    return changed


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="change nothing; exit 1 if stale")
    args = parser.parse_args(argv)
    if args.check:
        bad = stale()
        for name in bad:
            print(f"{name}: a figure block differs from its result file", file=sys.stderr)
        return 1 if bad else 0
    changed = render_all()
    print(f"rendered: {', '.join(changed) or 'nothing changed'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
