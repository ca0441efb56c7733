"""What Ray costs per GRPO step: the smoke recipe under runtime=local and runtime=ray.

    python tools/bench_overhead.py                   # 3 rounds of local then ray, 8 GRPO steps each
    python tools/bench_overhead.py --steps 12 --rounds 5 --out outputs/bench_overhead

Both runs use the smoke recipe's model and data, GRPO only (no SFT, no eval,
no wandb), the same seed and ``OMP_NUM_THREADS`` (1 by default: Ray gives each
1-CPU actor one thread, so local mode gets the same). The Ray run starts its
own local cluster (``ray.address=local``); start-up is not in the step times.
The runs alternate (local, ray, local, ray, ...) so that a load change on a
shared machine hits both. Per runtime: the median over all its steps of
``timing_s/step`` and of each phase (metrics.jsonl), and the ratio ray / local.
Prints a table, then one JSON line, also written to ``docs/results/bench_overhead.json``
(``--result``; ``r2dist.results``: the command, commit, date and machine beside it).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

from r2dist import results

PHASES = ("step", "rollout", "reward", "ref", "update", "sync")


def run_one(runtime: str, out: Path, steps: int, threads: int) -> list[dict]:
    """The metrics.jsonl rows of the GRPO steps of one run."""
    cmd = [
        sys.executable, "-m", "r2dist.launch", "recipe=smoke", f"runtime={runtime}",
        f"output_dir={out}", "stages=[grpo]", f"grpo.steps={steps}", "eval.enabled=false",
        "resume=none", "logging.wandb=false", "logging.progress=false",
        f"checkpoint.every_n_steps={steps}",
    ]  # fmt: skip
    if runtime == "ray":
        cmd.append("ray.address=local")
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "RAY_AUTH_MODE": "disabled"}
    done = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if done.returncode != 0:
        tail = (done.stderr or done.stdout).strip().splitlines()[-1:] or ["no output"]
        raise RuntimeError(f"runtime={runtime} run failed ({done.returncode}): {tail[0]}")
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    rows = [r for r in rows if "timing_s/rollout" in r]
    if not rows:
        raise RuntimeError(f"{out / 'metrics.jsonl'}: no GRPO step rows (timing_s/rollout)")
    return rows


def medians(rows: list[dict]) -> dict[str, float]:
    out: dict[str, float] = {p: statistics.median(r[f"timing_s/{p}"] for r in rows) for p in PHASES}
    out["steps"] = len(rows)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=8)
    parser.add_argument("--rounds", type=int, default=3, help="local + ray pairs, alternating")
    parser.add_argument("--threads", type=int, default=1, help="OMP_NUM_THREADS of both runs")
    parser.add_argument("--out", type=Path, default=Path("outputs/bench_overhead"))
    parser.add_argument("--result", type=Path, default=results.default_path("bench_overhead"),
                        help="the result file to write (r2dist.results)")
    args = parser.parse_args(argv)
    if args.steps < 2 or args.rounds < 1 or args.threads < 1:
        print(
            f"error: need --steps >= 2, --rounds >= 1, --threads >= 1 "
            f"(got {args.steps}, {args.rounds}, {args.threads})",
            file=sys.stderr,
        )
        return 2
    rows: dict[str, list[dict]] = {"local": [], "ray": []}
    try:
        for _ in range(args.rounds):
            for runtime in rows:
                rows[runtime] += run_one(
                    runtime, args.out.resolve() / runtime, args.steps, args.threads
                )
    except RuntimeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    local, ray = medians(rows["local"]), medians(rows["ray"])
    ratio = ray["step"] / local["step"]
    print(
        f"smoke recipe, GRPO only, {args.rounds} x {args.steps} steps per runtime, "
        f"OMP_NUM_THREADS={args.threads}; median seconds"
    )
    print(f"{'phase':>8} {'local':>8} {'ray':>8} {'ray/local':>10}")
    for p in PHASES:
        print(f"{p:>8} {local[p]:>8.3f} {ray[p]:>8.3f} {ray[p] / local[p]:>10.2f}")
    record = {"bench": "overhead", "steps": args.steps, "rounds": args.rounds}
    figures = {**record, "local": local, "ray": ray, "ray_vs_local": ratio}
    print(json.dumps(figures))
    results.write(args.result, figures)
    return 0


if __name__ == "__main__":
    sys.exit(main())
