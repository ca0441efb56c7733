"""Wall time of each GPU recipe's CPU rehearsal, from the command to ``summary.json``.

    python tools/bench_rehearsal.py                          # the five GPU layouts
    python tools/bench_rehearsal.py --recipes grpo_7b --out outputs/bench_rehearsal

Each recipe runs ``python -m r2dist.launch recipe=NAME rehearsal=true
output_dir=OUT/NAME`` in a fresh output directory (docs/ray.md, "Rehearsing a
GPU layout on CPU"), one after the other. Prints one line per recipe, then one
JSON line, also written to ``docs/results/bench_rehearsal.json`` (``--result``;
``r2dist.results``: the command, commit, date and machine beside it).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from r2dist import results

RECIPES = ("grpo_7b", "grpo_7b_split", "grpo_7b_async", "grpo_3b", "sft_7b")


def rehearse(recipe: str, out: Path) -> dict:
    """One rehearsal in a fresh ``out``: its wall time and whether it wrote ``summary.json``."""
    shutil.rmtree(out, ignore_errors=True)
    cmd = [sys.executable, "-m", "r2dist.launch", f"recipe={recipe}", "rehearsal=true",
           f"output_dir={out}"]  # fmt: skip
    start = time.monotonic()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.monotonic() - start
    done = proc.returncode == 0 and (out / "summary.json").exists()
    if not done:
        print(proc.stderr[-2000:], file=sys.stderr)
    return {"wall_s": round(wall, 1), "ok": done}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--recipes", nargs="+", choices=RECIPES, default=list(RECIPES))
    parser.add_argument("--out", type=Path, default=Path("outputs/bench_rehearsal"))
    parser.add_argument("--result", type=Path, default=results.default_path("bench_rehearsal"),
                        help="the result file to write (r2dist.results)")  # fmt: skip
    args = parser.parse_args(argv)
    figures = {}
    for recipe in args.recipes:
        figures[recipe] = rehearse(recipe, args.out.resolve() / recipe)
        print(f"{recipe:15} {figures[recipe]['wall_s']:8.1f} s  {'ok' if figures[recipe]['ok'] else 'FAILED'}")
    print(json.dumps(figures))
    results.write(args.result, figures)
    return 0 if all(f["ok"] for f in figures.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
