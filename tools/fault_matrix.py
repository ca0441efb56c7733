"""The fault matrix: a worker SIGKILLed at each phase of a GRPO run, and what it costs.

    python tools/fault_matrix.py                 # every cell; writes the JSON and the docs table
    python tools/fault_matrix.py --cells mid_sync_start reward_scoring
    python tools/render_figures.py               # the docs table again from the JSON

Each cell runs the GRPO stage of a smoke-sized run (the tiny model, runtime=ray,
1 learner rank, 1 rollout worker, 1 reward worker unless the cell says otherwise,
4 steps, a checkpoint every 2) in-process on one private Ray cluster, with a fault armed through
``r2dist.faults`` (the worker kills its own process at a named point). Rollout
and reward cells must finish every step with the per-step metrics and the final
weights of an uninterrupted run with the same seed; learner cells must stop with
one ``LearnerGroupError`` line and continue under ``resume=auto`` to the same
metrics and weights. The result goes to ``docs/results/fault_matrix.json``
(``r2dist.results``) and ``tools/render_figures.py`` renders the table in
``docs/ray.md`` from it (``tests/test_fault_matrix.py`` runs the same cells).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import sys
import time
from collections.abc import Iterable
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "docs" / "results" / "fault_matrix.json"
STEPS, CHECKPOINT_EVERY = 4, 2
# Metrics that are wall-clock measurements: the only ones a fault may change.
TIMED = ("time", "timing_s/", "perf/", "async/rollout_idle_ratio", "async/learner_idle_ratio")

# outcome -> what it means (docs/ray.md's table says it per cell)
SAME, RESUMED, DIFFERS, FAILED = "same", "resumed", "differs", "failed"
OUTCOMES = {
    SAME: "finished every step; metrics and weights equal the uninterrupted run",
    RESUMED: "stopped with one line; resume=auto reached the same metrics and weights",
    DIFFERS: "finished every step; metrics differ from step {first_difference}",
    FAILED: "did not finish, or resumed to other weights",
}


@dataclasses.dataclass(frozen=True)
class Cell:
    """One kill: which worker, at which ``r2dist.faults`` point, the how-manieth time."""

    name: str
    worker: str  # rollout | reward | learner
    phase: str
    point: str
    nth: int
    expect: str  # an OUTCOMES key
    staleness: int = 0  # algorithm.max_staleness
    ranks: int = 1  # learner.num_ranks
    workers: int = 1  # rollout.num_workers
    default: bool = False  # in the default test tier
    note: str = ""


CELLS = [
    Cell("rollout_generation", "rollout", "generation (step 2, right after step 1 was logged)",
         "rollout.sample", 2, SAME),
    Cell("mid_sync_start", "rollout", "weight transfer, before the first chunk",
         "rollout.sync_start", 1, SAME, default=True),
    Cell("mid_sync_chunk", "rollout", "weight transfer, during the first chunk",
         "rollout.sync_chunk", 1, SAME),
    Cell("mid_sync_finish", "rollout", "weight transfer, after the first chunk",
         "rollout.sync_finish", 1, SAME),
    Cell("rollout_async", "rollout", "asynchronous queue (max_staleness=1), generating step 2's batch",
         "rollout.sample", 2, DIFFERS, staleness=1,
         note="the batch its version sampled is gone; it is sampled again at the next version "
         "(staleness 0), so from step 2 on the run differs from the uninterrupted one by design"),
    Cell("reward_scoring", "reward", "scoring (step 2)", "reward.score", 2, SAME, default=True),
    Cell("learner_update", "learner", "learner update (step 4)", "learner.update", 4, RESUMED,
         default=True),
    Cell("learner_sync", "learner", "weight transfer, before the first chunk (after step 3)",
         "learner.sync", 3, RESUMED),
    Cell("learner_checkpoint", "learner", "checkpoint writing (step 4, before COMPLETE)",
         "learner.save", 2, RESUMED),
    Cell("mid_sync_chunk_two_workers", "rollout", "weight transfer, during the first chunk, "
         "2 rollout workers", "rollout.sync_chunk", 1, SAME, workers=2,
         note="the live worker, freed from the transfer, gets the sync again"),
    Cell("learner_sync_two_ranks", "learner", "weight transfer, before the first chunk (after "
         "step 3), 2 ZeRO-3 ranks", "learner.sync", 3, RESUMED, ranks=2,
         note="the first rank there dies; the other, in the ZeRO-3 gather, is stopped"),
    Cell("learner_async", "learner", "asynchronous queue (max_staleness=1), update of step 4",
         "learner.update", 4, RESUMED, staleness=1),
]
BY_NAME = {c.name: c for c in CELLS}


# ----------------------------------------------------------------------------- running


def world(root: Path) -> tuple[dict[str, Path], Path]:
    """The Ray tests' tiny dataset and model (``tests/ray_fixtures.py``), built once."""
    sys.path.insert(0, str(REPO / "tests"))
    from ray_fixtures import build_world

    return build_world(root)


def config(root: Path, splits: dict[str, Path], model: Path, out: Path, cell: Cell):
    sys.path.insert(0, str(REPO / "tests"))
    from ray_fixtures import tiny_config

    cfg = tiny_config(
        root,
        data={"source": "disk", "train_path": str(splits["train"]), "eval_path": str(splits["eval"])},
        eval={"enabled": False},
        logging={"wandb": False, "progress": False},
        grpo={"steps": STEPS},
        checkpoint={"every_n_steps": CHECKPOINT_EVERY},
        algorithm={"max_staleness": cell.staleness},
        learner={"num_ranks": cell.ranks},
        rollout={"num_workers": cell.workers},
    )
    cfg.output_dir, cfg.stages = str(out), ["grpo"]
    cfg.model = dataclasses.replace(cfg.model, name_or_path=str(model))
    return cfg


def fault_file(root: Path) -> Path:
    """What ``R2DIST_FAULT`` names for the cluster's workers."""
    return root / "fault.json"


def start_cluster(root: Path) -> None:
    """A private Ray cluster whose workers can arm faults from ``fault_file(root)``."""
    sys.path.insert(0, str(REPO / "tests"))
    from ray_fixtures import start_local_ray

    start_local_ray(num_cpus=8, env={"R2DIST_FAULT": str(fault_file(root))})


def timed_run(cfg) -> tuple[float, Exception | None]:
    """(seconds, the error the run stopped with or None)."""
    from r2dist.train import pipeline

    start = time.monotonic()
    try:
        pipeline.run(cfg)
    except Exception as exc:  # noqa: BLE001 - the learner cells' outcome
        return time.monotonic() - start, exc
    return time.monotonic() - start, None


def _rows(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]


def metrics(out: Path) -> list[dict]:
    """Per-step metrics without the wall-clock ones."""
    return [{k: v for k, v in r.items() if not k.startswith(TIMED)} for r in _rows(out)]


def step_seconds(out: Path) -> float:
    """The GRPO steps' own time (a recovery inside a step counts; actor start-up does not)."""
    return sum(r["timing_s/step"] for r in _rows(out))


def weights(out: Path) -> dict:
    from safetensors.torch import load_file

    return load_file(out / "models" / "grpo" / "model.safetensors")


def same_weights(a: dict, b: dict) -> bool:
    import torch

    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def first_difference(a: list[dict], b: list[dict]) -> int | None:
    """The first logged step whose metrics differ, or None."""
    for x, y in zip(a, b, strict=False):
        if x != y:
            return x["step"]
    return None if len(a) == len(b) else min(len(a), len(b)) + 1


class Matrix:
    """Baselines (uninterrupted runs, one per staleness) and cells, on one cluster."""

    def __init__(self, root: Path):
        self.root = root
        self.splits, self.model = world(root / "world")
        self.baselines: dict[tuple[int, int, int], dict] = {}

    def _cfg(self, name: str, cell: Cell):
        """A fresh output directory: a run left there would be resumed."""
        shutil.rmtree(self.root / name, ignore_errors=True)
        return config(self.root / "world", self.splits, self.model, self.root / name, cell)

    def baseline(self, cell: Cell) -> dict:
        """The uninterrupted run of ``cell``'s staleness and layout (run once)."""
        key = (cell.staleness, cell.ranks, cell.workers)
        if key not in self.baselines:
            out = self.root / "baseline_k{}_r{}_w{}".format(*key)
            seconds, error = timed_run(self._cfg(out.name, cell))
            if error is not None:
                raise error
            self.baselines[key] = {
                "seconds": seconds, "step_s": step_seconds(out),
                "metrics": metrics(out), "weights": weights(out),
            }
        return self.baselines[key]

    def run(self, cell: Cell) -> dict:
        """Run ``cell``; its observed outcome and cost (compare ``outcome`` with ``cell.expect``)."""
        base = self.baseline(cell)
        cfg = self._cfg(cell.name, cell)
        fault = fault_file(self.root)
        fault.with_name(fault.name + ".fired").unlink(missing_ok=True)
        fault.write_text(json.dumps({"point": cell.point, "nth": cell.nth}))
        seconds, error = timed_run(cfg)
        fired = not fault.exists()
        fault.unlink(missing_ok=True)
        out = Path(cfg.output_dir)
        result = {"name": cell.name, "fired": fired, "error": _line(error)}
        steps_lost, extra_s = 0, None
        if error is not None:
            logged = len(metrics(out)) if (out / "metrics.jsonl").exists() else 0
            resumed_from = max((_step(p) for p in (out / "checkpoints").glob("step_*/COMPLETE")), default=0)
            steps_lost = logged - resumed_from
            more, error2 = timed_run(cfg)  # the same command: resume=auto
            extra_s = seconds + more - base["seconds"]  # whole runs: a second start-up
            result["resume_error"] = _line(error2)
        got = metrics(out) if (out / "metrics.jsonl").exists() else []
        finished = (out / "models" / "grpo" / "model.safetensors").exists()
        if extra_s is None and got:
            extra_s = step_seconds(out) - base["step_s"]
        equal = finished and got == base["metrics"] and same_weights(weights(out), base["weights"])
        result.update(
            steps=[r["step"] for r in got],
            steps_lost=steps_lost,
            extra_s=None if extra_s is None else round(extra_s, 1),
            first_difference=first_difference(got, base["metrics"]),
            outcome=_outcome(error, finished, equal, [r["step"] for r in got]),
        )
        return result


def _step(complete: Path) -> int:
    return int(complete.parent.name.removeprefix("step_"))


def _line(error: Exception | None) -> str | None:
    return None if error is None else f"{type(error).__name__}: {error}"


def _outcome(error, finished: bool, equal: bool, steps: list[int]) -> str:
    """Every step logged once, in order, and an exported model, else FAILED."""
    if steps != list(range(1, STEPS + 1)) or not finished:
        return FAILED
    if error is not None:
        one_line = "\n" not in str(error) and "resume=auto" in str(error)
        return RESUMED if equal and one_line else FAILED
    return SAME if equal else DIFFERS


# ----------------------------------------------------------------------------- the record


def figures(results: Iterable[dict]) -> dict:
    """The result file's figures: the layout, then one entry per cell."""
    cells = [{**dataclasses.asdict(BY_NAME[r["name"]]), **r} for r in results]
    return {
        "layout": "1 learner rank (DeepSpeed ZeRO-3), 1 rollout worker, 1 reward worker "
        "unless the cell says otherwise",
        "steps": STEPS,
        "checkpoint_every": CHECKPOINT_EVERY,
        "cells": cells,
    }


def table(doc: dict) -> str:
    """The markdown table docs/ray.md shows, from the result file (``tools/render_figures.py``)."""
    from render_figures import provenance

    f = doc["figures"]
    head = [
        f"{provenance(doc)}; {f['layout']}; {f['steps']} GRPO steps, a checkpoint every "
        f"{f['checkpoint_every']}. Extra seconds: a run that finished, its steps' time "
        "minus the uninterrupted run's (the recovery happens inside a step); a learner cell, "
        "the stopped run and its resume minus the uninterrupted run, whole runs with their "
        "start-up. Steps lost: steps that had been logged and ran again after resume=auto "
        "(the step in progress at the kill runs again too).",
        "",
        "| worker | killed at | steps lost | extra s | outcome |",
        "|---|---|---|---|---|",
    ]
    rows = [
        f"| {c['worker']} | {c['phase']} (`{c['point']}` #{c['nth']}) | {c['steps_lost']} "
        f"| {'-' if c['extra_s'] is None else format(c['extra_s'], '+.1f')} | {describe(c)} |"
        for c in f["cells"]
    ]
    return "\n".join(head + rows) + "\n"


def describe(cell: dict) -> str:
    text = OUTCOMES[cell["outcome"]].format(first_difference=cell["first_difference"])
    return f"{text}: {cell['note']}" if cell["note"] else text


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cells", nargs="*", choices=sorted(BY_NAME), help="default: all")
    parser.add_argument("--root", type=Path, default=Path("/tmp/r2dist_fault_matrix"))
    parser.add_argument("--result", type=Path, default=RESULTS, help="the result file to write")
    args = parser.parse_args(argv)
    import ray

    os.environ.setdefault("DS_ACCELERATOR", "cpu")
    args.root.mkdir(parents=True, exist_ok=True)
    start_cluster(args.root)
    try:
        matrix = Matrix(args.root)
        results = []
        for cell in [BY_NAME[n] for n in args.cells] if args.cells else CELLS:
            results.append(matrix.run(cell))
            print(json.dumps(results[-1]), flush=True)
    finally:
        ray.shutdown()
    from render_figures import render_all

    from r2dist import results as result_files

    result_files.write(args.result, figures(results))
    if args.result == RESULTS:
        render_all()
    bad = [r["name"] for r in results if r["outcome"] != BY_NAME[r["name"]].expect or not r["fired"]]
    print(f"wrote {args.result} and the docs' figure blocks; unexpected: {bad or 'none'}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
