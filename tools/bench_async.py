"""What the asynchronous actor-learner buys: step time at max_staleness 0 and 1, and learning.

    python tools/bench_async.py                       # SFT model, then speed, then learning
    python tools/bench_async.py --parts speed --steps 12 --rounds 3
    python tools/bench_async.py --parts learning --out outputs/bench_async
    python tools/bench_async.py --steps 4 --rounds 1 --override sft.steps=20 --override grpo.steps=4  # quick check

One SFT model is trained first with the ``local`` recipe (``stages=[sft]``, kept in
``--out`` and reused by later calls); both parts start GRPO from it, so responses
have the lengths of a trained model rather than a random one's.

- **speed**: the local recipe's GRPO stage under ``runtime=ray`` (its own local
  cluster; ``OMP_NUM_THREADS=--ray-threads``, 1 by default, so that the rollout and
  the learner actor each compute on one of the 2 cores, the share Ray gives a
  1-CPU actor when the variable is unset), ``algorithm.max_staleness`` 0 and 1 alternating for
  ``--rounds`` rounds on this machine, ``--steps`` steps each, no eval, no wandb.
  Per k: the median step wall time (``timing_s/step``) and tokens/s after
  ``--warmup`` steps of each run, the medians of the phases, and ``speedup`` =
  sync step time / async step time, with the per-round ratios beside it.
- **learning**: the local recipe's GRPO stage (``runtime=local``, all of its steps)
  at k = 0 and k = 1 from the same SFT model, each evaluated on the same held-out
  scenes; paired over scenes, the difference k1 - k0 in reward (all scenes) and in
  per-scene mean ``stp3`` L2 (the scenes both answer validly), with standard errors.

Prints a table per part, then one JSON line with every figure (``speedup`` among
them) as the last line, and writes it to ``docs/results/bench_async.json``
(``--result``; ``r2dist.results``: the command, commit, date and machine beside it).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

from r2dist import results
from r2dist.sweep.report import paired, run_figures
from r2dist.sweep.stats import mean_se

PHASES = ("step", "rollout", "learner_waits_for_rollout", "reward", "ref", "update", "sync")
QUIET = ["logging.wandb=false", "logging.progress=false", "resume=none"]


OVERRIDES: list[str] = []  # --override: appended to every run's command line


def launch(args: list[str], threads: int) -> None:
    cmd = [sys.executable, "-m", "r2dist.launch", "recipe=local", *QUIET, *args, *OVERRIDES]
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "RAY_AUTH_MODE": "disabled"}
    done = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if done.returncode != 0:
        tail = (done.stderr or done.stdout).strip().splitlines()[-3:] or ["no output"]
        raise RuntimeError(f"{' '.join(args)} failed ({done.returncode}): {' | '.join(tail)}")


def sft_model(out: Path, threads: int) -> Path:
    """The local recipe's SFT model, trained once into ``out/sft``."""
    model = out / "sft" / "models" / "sft"
    if not (model / "config.json").is_file():
        launch([f"output_dir={out / 'sft'}", "stages=[sft]", "eval.enabled=false"], threads)
    return model


def grpo_args(out: Path, model: Path, k: int) -> list[str]:
    return [
        f"output_dir={out}", "stages=[grpo]", f"model.name_or_path={model}",
        f"algorithm.max_staleness={k}",
    ]  # fmt: skip


def step_rows(out: Path) -> list[dict]:
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    rows = [r for r in rows if "timing_s/step" in r and "async/staleness_max" in r]
    if not rows:
        raise RuntimeError(f"{out / 'metrics.jsonl'}: no GRPO step rows")
    return rows


# ----------------------------------------------------------------- speed


def speed(out: Path, model: Path, steps: int, rounds: int, warmup: int, threads: int) -> dict:
    """``threads``: OMP_NUM_THREADS of the Ray runs (their actors inherit it)."""
    rows: dict[int, list[list[dict]]] = {0: [], 1: []}
    for r in range(rounds):
        for k in rows:
            run = out / f"speed_k{k}_round{r}"
            launch(
                [*grpo_args(run, model, k), "runtime=ray", "ray.address=local", f"grpo.steps={steps}",
                 "eval.enabled=false", f"checkpoint.every_n_steps={steps}"],
                threads,
            )  # fmt: skip
            rows[k].append(step_rows(run)[warmup:])
    per_k = {k: summary([row for run in runs for row in run]) for k, runs in rows.items()}
    per_round = [
        statistics.median(r["timing_s/step"] for r in a) / statistics.median(r["timing_s/step"] for r in b)
        for a, b in zip(rows[0], rows[1], strict=True)
    ]
    return {
        "k0": per_k[0], "k1": per_k[1],
        "speedup": per_k[0]["step"] / per_k[1]["step"],
        "speedup_per_round": per_round,
    }  # fmt: skip


def summary(rows: list[dict]) -> dict:
    out = {p: statistics.median(r[f"timing_s/{p}"] for r in rows) for p in PHASES}
    out["tokens_per_s"] = statistics.median(r["perf/tokens_per_s"] for r in rows)
    out["staleness_mean"] = statistics.fmean(r["async/staleness_mean"] for r in rows)
    out["rollout_idle_ratio"] = statistics.median(r["async/rollout_idle_ratio"] for r in rows)
    out["learner_idle_ratio"] = statistics.median(r["async/learner_idle_ratio"] for r in rows)
    out["steps"] = len(rows)
    return out


# ----------------------------------------------------------------- learning


def learning(out: Path, model: Path, threads: int) -> dict:
    """Both GRPO runs, paired over scenes as a sweep's report pairs its variants."""
    runs = {}
    for k in (0, 1):
        run = out / f"learning_k{k}"
        launch(grpo_args(run, model, k), threads)
        runs[k] = run_figures(run)
    try:
        diffs = paired(runs[1][1], runs[0][1], str(out / "learning_k1"))
    except ValueError as exc:
        raise RuntimeError(str(exc)) from None
    return {
        "scenes": len(diffs["reward"]), "both_valid": len(diffs["l2_avg"]),
        "k0": stage_figures(runs[0][0]), "k1": stage_figures(runs[1][0]),
        "reward_diff": mean_se(diffs["reward"]), "l2_diff_m": mean_se(diffs["l2_avg"]),
    }  # fmt: skip


def stage_figures(figures: dict) -> dict:
    return {"l2_avg": figures["l2_avg"], "reward": figures["reward"]}


# ----------------------------------------------------------------- report


def print_speed(s: dict) -> None:
    print(f"\nspeed: runtime=ray, local recipe's GRPO stage, medians over {s['k0']['steps']} steps per k")
    print(f"{'':>26} {'k=0':>8} {'k=1':>8}")
    for key in (*PHASES, "tokens_per_s", "staleness_mean", "rollout_idle_ratio", "learner_idle_ratio"):
        print(f"{key:>26} {s['k0'][key]:>8.3f} {s['k1'][key]:>8.3f}")
    rounds = ", ".join(f"{r:.2f}" for r in s["speedup_per_round"])
    print(f"speedup (k=0 step / k=1 step): {s['speedup']:.2f}x  (per round: {rounds})")


def shown(value: float | None, spec: str = ".3f") -> str:
    """A figure, or "-" where none could be computed (no valid answer)."""
    return "-" if value is None or (isinstance(value, float) and math.isnan(value)) else format(value, spec)


def print_learning(s: dict) -> None:
    print(f"\nlearning: runtime=local, {s['scenes']} held-out scenes ({s['both_valid']} both valid)")
    for k in ("k0", "k1"):
        print(f"  {k}: stp3 L2 avg {shown(s[k]['l2_avg'])} m, reward {shown(s[k]['reward'])}")
    r, l2 = s["reward_diff"], s["l2_diff_m"]
    print(
        f"  k1 - k0: reward {shown(r['mean'], '+.3f')} +- {shown(r['se'])}, "
        f"stp3 L2 avg {shown(l2['mean'], '+.3f')} +- {shown(l2['se'])} m (s.e., paired per scene)"
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--parts", default="speed,learning", help="speed, learning or both")
    parser.add_argument("--steps", type=int, default=12, help="GRPO steps per speed run")
    parser.add_argument("--rounds", type=int, default=2, help="k=0 + k=1 pairs, alternating")
    parser.add_argument("--warmup", type=int, default=2, help="first steps of a run left out")
    parser.add_argument("--threads", type=int, default=2, help="OMP_NUM_THREADS of the local runs")
    parser.add_argument("--ray-threads", type=int, default=1, help="OMP_NUM_THREADS of the Ray runs")
    parser.add_argument("--out", type=Path, default=Path("outputs/bench_async"))
    parser.add_argument("--result", type=Path, default=results.default_path("bench_async"),
                        help="the result file to write (r2dist.results)")
    parser.add_argument("--override", action="append", default=[], metavar="KEY=VALUE",
                        help="added to every run (e.g. a quick check: sft.steps=20)")
    args = parser.parse_args(argv)
    OVERRIDES[:] = args.override
    parts = set(args.parts.split(","))
    if not parts <= {"speed", "learning"} or args.steps <= args.warmup or args.rounds < 1:
        print("error: --parts from speed,learning; --steps > --warmup; --rounds >= 1", file=sys.stderr)
        return 2
    out = args.out.resolve()
    record: dict = {"bench": "async"}
    try:
        model = sft_model(out, args.threads)
        if "learning" in parts:
            record["learning"] = learning(out, model, args.threads)
            print_learning(record["learning"])
        if "speed" in parts:
            record["speed"] = speed(out, model, args.steps, args.rounds, args.warmup, args.ray_threads)
            print_speed(record["speed"])
            record["speedup"] = record["speed"]["speedup"]
    except RuntimeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(record))
    results.write(args.result, record)
    return 0


if __name__ == "__main__":
    sys.exit(main())
