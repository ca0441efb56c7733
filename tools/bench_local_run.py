"""The local run's figures: ``recipe=local`` from scratch, its wall time and what it learned.

    python tools/bench_local_run.py                       # writes docs/results/local_run.json
    python tools/bench_local_run.py --out /tmp/local --override grpo.steps=4 --result /tmp/r.json

Runs ``python -m r2dist.launch recipe=local output_dir=OUT resume=none`` (the
data cache is the recipe's: delete ``~/.cache/r2dist/data`` first to include
its generation) and records: the wall time, the peak RSS of the run's process,
the GRPO step's median time, each stage's evaluation (``summary.json``: valid
answers, ``stp3`` L2 and collision, reward terms) and GRPO − SFT paired over the
held-out scenes (reward over all, per-scene ``stp3`` L2 avg over those both answer
validly), with standard errors. The README's local-run table is rendered from
the result file (``tools/render_figures.py``).
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from r2dist import results
from r2dist.sweep.report import paired
from r2dist.sweep.stats import mean_se
from r2dist.tracking.keys import ACTOR_PG_LOSS, timing

STAGE_KEYS = ("valid_rate", "stp3", "reward")  # what the table shows of each evaluation


def per_sample(out: Path, stage: str) -> dict[str, dict]:
    rows = (out / "eval" / stage / "per_sample.jsonl").read_text().splitlines()
    return {r["id"]: r for r in map(json.loads, rows)}


def grpo_step_median(out: Path) -> float:
    """The median ``timing_s/step`` over the GRPO steps of ``metrics.jsonl``."""
    rows = map(json.loads, (out / "metrics.jsonl").read_text().splitlines())
    return statistics.median(r[timing("step")] for r in rows if ACTOR_PG_LOSS in r)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("outputs/bench_local_run"))
    parser.add_argument("--override", action="append", default=[], metavar="KEY=VALUE",
                        help="added to the run's command line (a quick check: grpo.steps=4)")  # fmt: skip
    parser.add_argument("--result", type=Path, default=results.default_path("local_run"),
                        help="the result file to write (r2dist.results)")  # fmt: skip
    args = parser.parse_args(argv)
    out = args.out.resolve()
    cmd = [sys.executable, "-m", "r2dist.launch", "recipe=local", f"output_dir={out}",
           "resume=none", *args.override]  # fmt: skip
    start = time.monotonic()
    if subprocess.run(cmd).returncode != 0:
        print(f"error: {' '.join(cmd[1:])} failed", file=sys.stderr)
        return 1
    wall = time.monotonic() - start
    peak_kib = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss  # KiB on Linux
    stages = json.loads((out / "summary.json").read_text())["stages"]
    diffs = paired(per_sample(out, "grpo"), per_sample(out, "sft"), str(out))
    r, d = mean_se(diffs["reward"]), mean_se(diffs["l2_avg"])
    figures = {
        "wall_s": round(wall, 1),
        "peak_rss_gb": round(peak_kib / 2**20, 2),
        "grpo_step_median_s": round(grpo_step_median(out), 2),
        "paired_grpo_minus_sft": {
            "reward": [r["mean"], r["se"]],
            "l2_avg_m": [d["mean"], d["se"]],
            "n_both_valid": d["n"],
        },
        "stages": {name: {k: m[k] for k in STAGE_KEYS} for name, m in stages.items()},
    }
    print(json.dumps(figures))
    results.write(args.result, figures)
    return 0


if __name__ == "__main__":
    sys.exit(main())
