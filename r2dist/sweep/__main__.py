"""``python -m r2dist.sweep SWEEP.yaml [--out DIR] [--max-concurrent N] [--dry-run] [--report-only] [--result PATH]``.

Runs the sweep's shared stages, then its variants, as Ray Tune trials (on the
cluster ``RAY_ADDRESS`` names, else a local one), then writes the report
(``report.json``, ``report.md``, one plot per group) into the output directory.
Run the same command again to resume: finished trials are kept, unfinished
ones continue from their checkpoints. ``--dry-run`` resolves and checks every
run's config and prints the runs; it writes nothing. ``--result PATH`` also
writes the report as a result file (``r2dist.results``), as
``docs/results/paper_small.json`` is, with this invocation's wall time.
``--report-only`` writes the report from the finished runs already in the
output directory with today's report code: it trains nothing and starts no Ray.
With ``--result`` over the result file the training invocation wrote, it keeps
that file's wall time and records its commit as ``trained_at``.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from r2dist.sweep.spec import Sweep, SweepError, load_sweep


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m r2dist.sweep", description=__doc__.split("\n")[0])
    parser.add_argument("sweep", type=Path, help="a sweep YAML file (recipes/sweeps/)")
    parser.add_argument("--out", type=Path, default=None, help="default: outputs/sweeps/<name>")
    parser.add_argument("--max-concurrent", type=int, default=None, help="trials at once (default: the sweep file's)")
    parser.add_argument("--cpus-per-trial", type=float, default=None, help="default: the sweep file's")
    parser.add_argument("--dry-run", action="store_true")
    parser.add_argument("--report-only", action="store_true",
                        help="report the finished runs in OUT; train nothing")  # fmt: skip
    parser.add_argument("--result", type=Path, default=None,
                        help="also write the report as a result file (r2dist.results)")  # fmt: skip
    args = parser.parse_args(argv)
    try:
        name = load_sweep(args.sweep, ".").name
        out = (args.out or Path("outputs/sweeps") / name).resolve()
        sweep = load_sweep(args.sweep, out)
        configs = sweep.configs()
    except SweepError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    concurrent = args.max_concurrent or sweep.max_concurrent
    cpus = args.cpus_per_trial or sweep.cpus_per_trial
    if args.dry_run:
        for run in (*sweep.shared_runs, *sweep.variant_runs):
            cfg = configs[run.key]
            print(f"{run.key}: recipe={run.recipe} stages={cfg.stages} {' '.join(run.overrides)}")
        print(f"{len(configs)} runs; baseline {sweep.baseline}; output {out}")
        print(f"trials at once: {concurrent}, CPUs each: {cpus}")
        return 0
    from r2dist.sweep.report import write_report
    from r2dist.sweep.runner import SweepRunError, run_sweep

    out.mkdir(parents=True, exist_ok=True)
    start = time.monotonic()
    try:
        if args.report_only:
            _check_finished(sweep)
        else:
            run_sweep(sweep, out, concurrent, cpus)
    except SweepRunError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    report = write_report(sweep, out)
    if args.result is not None:
        figures = {k: v for k, v in report.items() if k != "plots"}
        if args.report_only:
            figures.update(_training_of(args.result))
        else:
            figures["wall_s"] = round(time.monotonic() - start, 1)
        from r2dist import results

        results.write(args.result, figures)
    print((out / "report.md").read_text())
    print(f"report: {out / 'report.md'} ({len(report['variants'])} variants, plots: {len(report['plots'])})")
    return 0


def _check_finished(sweep: Sweep) -> None:
    """A report of runs that never finished would pair half-trained models: name them."""
    from r2dist.sweep.runner import SweepRunError, unfinished_runs

    runs = (*sweep.shared_runs, *sweep.variant_runs)
    unfinished = unfinished_runs(runs)
    if unfinished:
        raise SweepRunError(
            f"--report-only: {len(unfinished)} of {len(runs)} run(s) have not finished "
            f"({', '.join(unfinished)}); run the sweep without --report-only to train them"
        )


def _training_of(result: Path) -> dict:
    """What the result file the training invocation wrote says of it: its wall time and
    the commit that trained (nothing when there is no such file)."""
    from r2dist import results

    if not result.exists():
        return {}
    before = results.load(result)
    trained_at = before["figures"].get("trained_at", before["commit"])
    return {"wall_s": before["figures"].get("wall_s"), "trained_at": trained_at}


if __name__ == "__main__":
    sys.exit(main())
