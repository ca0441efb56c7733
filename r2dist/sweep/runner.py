"""Runs a sweep's r2dist runs as Ray Tune trials: the shared stages first, then the variants.

Ray Tune schedules the trials (``max_concurrent_trials``, each with the CPUs and
GPUs its recipe asks for), records them in ``OUT/tune/<phase>``, and on a
second call restores that experiment: finished trials are not run again, and
unfinished or failed ones start again, where the r2dist run inside continues
from its own checkpoints (``resume=auto``). A trial is the whole pipeline of
one config (``r2dist.train.pipeline.run``) in the Tune worker process.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from pathlib import Path

import ray
from ray import tune

from r2dist.config import Config
from r2dist.sweep.spec import Run, Sweep

log = logging.getLogger(__name__)


class SweepRunError(RuntimeError):
    """Some trials failed; the message names them and where their errors are."""


def trial_resources(cfg: Config, cpus_per_trial: float) -> dict[str, float]:
    """What one trial reserves: the sweep's CPUs per trial (a fraction lets more trials
    than cores share the machine, one torch thread each); a Ray run places its own
    actors, so its trial holds the CPUs for the driver only."""
    if cfg.runtime == "ray":
        return {"cpu": cpus_per_trial}
    gpus = cfg.ray.num_gpus_per_learner if cfg.rollout.engine == "vllm" else 0
    return {"cpu": cpus_per_trial, **({"gpu": gpus} if gpus else {})}


def run_trial(config: dict) -> None:
    """Tune's trainable: one r2dist run, reported once when it ends.

    Torch gets as many threads as the trial reserved CPUs: Ray does not set
    ``OMP_NUM_THREADS`` for a Tune trial, and torch's default (every core) would
    oversubscribe the machine when trials run side by side.
    """
    import torch

    from r2dist.recipes import load_config
    from r2dist.train.pipeline import run

    cpus = tune.get_context().get_trial_resources().required_resources.get("CPU", 1)
    torch.set_num_threads(max(1, int(cpus)))
    spec = config["run"]
    # Names resolve at the trial's start: a run it continues from has written its model.
    summary = run(load_config(spec["recipe"], list(spec["overrides"]), resolve_names=True))
    tune.report({"stages_evaluated": len(summary["stages"]), "torch_threads": torch.get_num_threads()})


def unfinished_runs(runs: Sequence[Run]) -> list[str]:
    """The keys of the runs that have not written their summary.json (a finished run has)."""
    return [r.key for r in runs if not (Path(r.output_dir) / "summary.json").exists()]


def _runs_file(path: Path) -> Path:
    return path.with_name(f"{path.name}_runs.json")


def _check_unchanged(path: Path, params: list[dict]) -> None:
    """Tune restores the runs it was started with, so a sweep file edited since then
    would be resumed as it was: stop and say which runs changed instead."""
    stored = json.loads(_runs_file(path).read_text()) if _runs_file(path).exists() else None
    if stored is None or stored == params:
        return
    before, now = ({p["key"]: p for p in ps} for ps in (stored, params))
    changed = sorted(k for k in before.keys() | now.keys() if before.get(k) != now.get(k))
    raise SweepRunError(
        f"the sweep's {path.name} runs changed since {path} was started: {', '.join(changed)}. "
        f"Resume with the sweep file as it was, or delete {path} and those runs' output "
        "directories (or pass another --out) to start them afresh."
    )


def run_sweep(sweep: Sweep, out: Path, max_concurrent: int, cpus_per_trial: float) -> None:
    """Run every shared stage, then every variant; raise naming the trials that failed."""
    configs = sweep.configs()
    owns_ray = not ray.is_initialized()
    if owns_ray:
        ray.init(address=None, include_dashboard=False)
    try:
        for phase, runs in (("shared", sweep.shared_runs), ("variants", sweep.variant_runs)):
            if runs:
                _run_phase(phase, runs, configs, out / "tune", max_concurrent, cpus_per_trial)
    finally:
        if owns_ray:
            ray.shutdown()


def _run_phase(
    phase: str,
    runs: Sequence[Run],
    configs: dict[str, Config],
    storage: Path,
    max_concurrent: int,
    cpus_per_trial: float,
) -> None:
    resources = trial_resources(configs[runs[0].key], cpus_per_trial)
    trainable = tune.with_resources(run_trial, resources)
    path = storage / phase
    params = [{"key": r.key, "recipe": r.recipe, "overrides": list(r.overrides)} for r in runs]
    if tune.Tuner.can_restore(str(path)):
        _check_unchanged(path, params)
        log.info("sweep: restoring %s (finished trials are kept)", path)
        tuner = tune.Tuner.restore(str(path), trainable, resume_unfinished=True, resume_errored=True)
    else:
        storage.mkdir(parents=True, exist_ok=True)
        _runs_file(path).write_text(json.dumps(params, indent=1))
        tuner = tune.Tuner(
            trainable,
            param_space={"run": tune.grid_search(params)},
            tune_config=tune.TuneConfig(max_concurrent_trials=max_concurrent),
            run_config=tune.RunConfig(name=phase, storage_path=str(storage), verbose=0),
        )
    results = tuner.fit()
    failed = [r for r in results if r.error is not None]
    if failed:
        names = ", ".join(f"{r.config['run']['key']} ({r.path})" for r in failed)
        raise SweepRunError(f"sweep phase '{phase}': {len(failed)} trial(s) failed: {names}")
    # On Ctrl+C Tune saves its state and returns from fit() without an error (and counts
    # the stopped trials as terminated): the next phase would start from shared runs that
    # never finished. A finished run is one that wrote its summary.
    unfinished = unfinished_runs(runs)
    if unfinished:
        raise SweepRunError(
            f"sweep phase '{phase}' was interrupted with {len(unfinished)} of {len(runs)} run(s) "
            f"unfinished ({', '.join(unfinished)}); run the same command again to resume"
        )
