"""How the GRPO step's cost grows with the work: tools/bench_grpo.py along each axis.

    python tools/bench_grpo_scaling.py [--group 8,4,16] [--tokens 64,128,256]
                                       [--prompts 8,4,16] [--runs 2] [--steps 5]
                                       [--plot docs/results/bench_grpo_scaling.png]

The points are the centre (the first value of each list that is also the bench's
default: G = 8, T = 64, P = 8) and every other value of one axis with the other two at
the centre: an axis at a time, not the full grid (7 points, not 27). Each point is one run of
``tools/bench_grpo.py`` in its own process (r2dist against TRL's ``GRPOTrainer`` on
the same work, ABBA order, the bootstrap interval; its micro-batch trial over those of
{16, 32, 64, 128} that divide P x G), so nothing of one point's models or caches is
left for the next.

Reported per point: both sides' median step, the ratio r2dist / TRL with its 95 %
interval, and each side's seconds per sampled token (step / (P x G x T)). The aim
(issue 23): ratio <= 0.6 at every point, and r2dist's cost per sampled token not
growing with G. The last line of output is a JSON object, also written to
``docs/results/bench_grpo_scaling.json`` (``--result``), with the plot beside it.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from r2dist import results

TOOLS = Path(__file__).resolve().parent
MICRO_BATCHES = (16, 32, 64, 128)
AXES = {"group": "G (samples per prompt)", "tokens": "T (new tokens per sample)", "prompts": "P (prompts per step)"}


@dataclass(frozen=True)
class Point:
    group: int
    tokens: int
    prompts: int

    @property
    def sampled_tokens(self) -> int:
        return self.group * self.tokens * self.prompts

    def label(self) -> str:
        return f"G={self.group} T={self.tokens} P={self.prompts}"


def int_list(text: str) -> list[int]:
    values = [int(v) for v in text.split(",")]
    if not values or any(v < 1 for v in values):
        raise argparse.ArgumentTypeError(f"expected positive integers separated by commas, got {text!r}")
    return values


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--group", type=int_list, default=[8, 4, 16], help="G values; the first is the centre")
    p.add_argument("--tokens", type=int_list, default=[64, 128, 256], help="T values; the first is the centre")
    p.add_argument("--prompts", type=int_list, default=[8, 4, 16], help="P values; the first is the centre")
    p.add_argument("--runs", type=int, default=2, help="bench_grpo --runs at each point")
    p.add_argument("--steps", type=int, default=5, help="bench_grpo --steps at each point")
    p.add_argument("--warmup", type=int, default=1, help="bench_grpo --warmup at each point")
    p.add_argument("--override", action="append", default=[], metavar="KEY=VALUE",
                   help="passed to every point's bench_grpo")  # fmt: skip
    p.add_argument("--work-dir", type=Path, default=Path("outputs/bench_grpo_scaling"))
    p.add_argument("--result", type=Path, default=results.default_path("bench_grpo_scaling"))
    p.add_argument("--plot", type=Path, default=None, help="default: the result file's path, .png")
    args = p.parse_args(argv)
    if args.group[0] < 2 or min(args.group) < 2:
        p.error("every --group value must be at least 2")
    return args


def points(args: argparse.Namespace) -> list[Point]:
    """The centre, then each axis's other values with the rest at the centre."""
    centre = Point(args.group[0], args.tokens[0], args.prompts[0])
    out = [centre]
    for axis in AXES:
        for value in getattr(args, axis)[1:]:
            point = Point(**{**vars(centre), axis: value})
            if point not in out:
                out.append(point)
    return out


def bench_point(args: argparse.Namespace, point: Point) -> dict:
    """One bench_grpo run at ``point`` in a fresh process; its result file's figures."""
    rows = point.group * point.prompts
    sizes = [m for m in MICRO_BATCHES if rows % m == 0] or [rows]
    work = args.work_dir / f"G{point.group}_T{point.tokens}_P{point.prompts}"
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "point.json"
        command = [
            sys.executable, str(TOOLS / "bench_grpo.py"),
            "--group", str(point.group), "--tokens", str(point.tokens), "--prompts", str(point.prompts),
            "--runs", str(args.runs), "--steps", str(args.steps), "--warmup", str(args.warmup),
            "--trial-steps", "1", "--profile-steps", "0",
            "--micro-batches", ",".join(map(str, sizes)),
            "--work-dir", str(work), "--result", str(out),
            *(f"--override={o}" for o in args.override),
        ]  # fmt: skip
        print(f"[scaling] {point.label()}: bench_grpo at micro-batches {sizes}", file=sys.stderr, flush=True)
        done = subprocess.run(command, stdout=subprocess.PIPE, text=True)
        if done.returncode != 0:
            raise SystemExit(f"bench_grpo_scaling: bench_grpo failed at {point.label()} (exit {done.returncode})")
        print(done.stdout, end="", flush=True)  # its table
        return results.load(out)["figures"]


def summary(point: Point, figures: dict) -> dict:
    n = point.sampled_tokens
    return {
        **vars(point),
        "sampled_tokens": n,
        "r2dist_step_s": figures["r2dist_step_s"],
        "trl_step_s": figures["trl_step_s"],
        "ratio": figures["ratio"],
        "ratio_ci95": figures["ratio_ci95"],
        "pairs": figures["pairs"],
        "micro_batch": figures["micro_batch"],
        "r2dist_us_per_token": round(1e6 * figures["r2dist_step_s"] / n, 1),
        "trl_us_per_token": round(1e6 * figures["trl_step_s"] / n, 1),
        "r2dist_phases_s": figures["r2dist_phases_s"],
        "trl_phases_s": figures["trl_phases_s"],
    }


def table(rows: list[dict]) -> str:
    lines = [
        "GRPO step as the work grows: tools/bench_grpo.py at each point (r2dist / TRL GRPOTrainer)",
        f"  {'point':22} {'r2dist s':>9} {'TRL s':>8} {'ratio':>6} {'95 % interval':>15} "
        f"{'r2dist us/tok':>14} {'TRL us/tok':>11}",
    ]
    for r in rows:
        point = Point(r["group"], r["tokens"], r["prompts"]).label()
        low, high = r["ratio_ci95"]
        lines.append(
            f"  {point:22} {r['r2dist_step_s']:9.3f} {r['trl_step_s']:8.3f} {r['ratio']:6.3f} "
            f"{f'[{low:.3f}, {high:.3f}]':>15} {r['r2dist_us_per_token']:14.1f} {r['trl_us_per_token']:11.1f}"
        )
    worst = max(rows, key=lambda r: r["ratio"])
    lines.append(f"  highest ratio {worst['ratio']:.3f} at {Point(worst['group'], worst['tokens'], worst['prompts']).label()}")
    return "\n".join(lines)


def plot(rows: list[dict], centre: Point, path: Path) -> None:
    """Ratio (top) and seconds per sampled token (bottom) against each axis, the others at the centre."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(12, 6.5), sharey="row")
    for col, (axis, title) in enumerate(AXES.items()):
        line = sorted(
            (r for r in rows if all(r[a] == getattr(centre, a) for a in AXES if a != axis)),
            key=lambda r: r[axis],
        )
        xs = [r[axis] for r in line]
        top, bottom = axes[0][col], axes[1][col]
        top.errorbar(xs, [r["ratio"] for r in line], marker="o", capsize=3,
                     # a percentile interval need not hold the ratio of medians itself
                     yerr=[[max(0.0, r["ratio"] - r["ratio_ci95"][0]) for r in line],
                           [max(0.0, r["ratio_ci95"][1] - r["ratio"]) for r in line]])  # fmt: skip
        top.axhline(0.6, color="grey", linestyle="--", linewidth=1)
        top.set_title(title)
        bottom.plot(xs, [r["r2dist_us_per_token"] for r in line], marker="o", label="r2dist")
        bottom.plot(xs, [r["trl_us_per_token"] for r in line], marker="s", label="TRL")
        for ax in (top, bottom):
            ax.set_xscale("log", base=2)
            ax.set_xticks(xs, [str(x) for x in xs])
        bottom.set_xlabel(title)
    axes[0][0].set_ylabel("step time r2dist / TRL (aim <= 0.6)")
    axes[1][0].set_ylabel("microseconds per sampled token")
    axes[1][0].legend()
    fig.suptitle("GRPO step cost as the work grows (others at " + centre.label() + ")")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    print(f"plot: {path}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    todo = points(args)
    rows = [summary(p, bench_point(args, p)) for p in todo]
    print(table(rows))
    figures = {"points": rows, "runs": args.runs, "steps": args.steps, "overrides": args.override}
    print(json.dumps(figures))
    results.write(args.result, figures)
    plot(rows, todo[0], args.plot or args.result.with_suffix(".png"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
