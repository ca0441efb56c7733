"""The smoke recipe end to end through the real CLI: every stage, the files a
user relies on, and kill-and-resume giving the same result as an uninterrupted run."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parent.parent
SMOKE_TIMEOUT_S = 600


def launch_args(out: Path, cache: Path, *extra: str) -> list[str]:
    return [
        sys.executable, "-m", "r2dist.launch", "recipe=smoke",
        f"output_dir={out}", f"data.cache_dir={cache}", *extra,
    ]


def env() -> dict[str, str]:
    e = dict(os.environ)
    e.update(WANDB_MODE="offline", HF_HUB_OFFLINE="1", OMP_NUM_THREADS="2", PYTHONUNBUFFERED="1")
    return e


def run_smoke(out: Path, cache: Path, *extra: str) -> subprocess.CompletedProcess:
    proc = subprocess.run(
        launch_args(out, cache, *extra), cwd=REPO, env=env(), capture_output=True, text=True,
        timeout=SMOKE_TIMEOUT_S,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def run_until(out: Path, cache: Path, ready, *extra: str) -> None:
    """Start a smoke run and SIGKILL it as soon as ``ready()`` holds."""
    proc = subprocess.Popen(
        launch_args(out, cache, *extra), cwd=REPO, env=env(),
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )
    deadline = time.monotonic() + SMOKE_TIMEOUT_S
    try:
        while not ready():
            assert proc.poll() is None, "the run ended before the kill point"
            assert time.monotonic() < deadline, "kill point never reached"
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def final_weights(out: Path) -> dict[str, torch.Tensor]:
    return load_file(str(out / "models" / "grpo" / "model.safetensors"))


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("data_cache")


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory, cache) -> Path:
    out = tmp_path_factory.mktemp("uninterrupted")
    run_smoke(out, cache)
    return out


@pytest.fixture(scope="module")
def four_step_run(tmp_path_factory, cache) -> Path:
    """Uninterrupted, with 4 GRPO steps: checkpoints at steps 6 and 8 to kill between."""
    out = tmp_path_factory.mktemp("uninterrupted4")
    run_smoke(out, cache, "grpo.steps=4")
    return out


def test_smoke_writes_summary_metrics_checkpoints_and_wandb(reference_run: Path):
    out = reference_run
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["stages"]) == {"base", "sft", "grpo"}
    for metrics in summary["stages"].values():
        assert set(metrics) >= {"stp3", "uniad", "autodrive_r2", "valid_rate", "reward"}
        assert set(metrics["stp3"]) >= {"l2_1s", "l2_2s", "l2_3s", "l2_avg", "collision_avg"}
        assert 0.0 <= metrics["valid_rate"] <= 1.0
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    logged = set().union(*rows)
    for key in (
        "actor/pg_loss", "actor/kl", "actor/clipfrac", "actor/entropy", "actor/grad_norm", "actor/lr",
        "reward/total/mean", "reward/format/mean", "reward/pos/mean", "reward/group_std/mean",
        "reward/frac_zero_std", "response_length/mean", "response_length/clip_ratio",
        "timing_s/rollout", "timing_s/reward", "timing_s/ref", "timing_s/update", "timing_s/sync",
        "timing_s/step", "perf/tokens_per_s", "eval/valid_rate", "sft/loss",
    ):
        assert key in logged, key
    assert (out / "config.yaml").exists()
    assert list((out / "wandb").glob("offline-run-*"))
    assert list((out / "media").rglob("*.png"))
    # Checkpoints and stage exports are HF directories that from_pretrained reloads.
    from transformers import AutoModelForImageTextToText

    checkpoints = sorted((out / "checkpoints").glob("step_*"))
    assert checkpoints and all((c / "COMPLETE").exists() for c in checkpoints)
    model = AutoModelForImageTextToText.from_pretrained(str(out / "models" / "grpo"))
    assert sum(p.numel() for p in model.parameters()) > 0


def test_rerun_with_resume_auto_does_nothing_more(reference_run: Path, cache: Path):
    before = (reference_run / "metrics.jsonl").read_text()
    proc = run_smoke(reference_run, cache)
    assert (reference_run / "metrics.jsonl").read_text() == before
    assert f"note: every phase of the run in {reference_run} is done" in proc.stderr


def _rows(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]


def _same_weights(a: Path, b: Path) -> None:
    wa, wb = final_weights(a), final_weights(b)
    assert wa.keys() == wb.keys()
    for name in wa:
        assert torch.equal(wa[name], wb[name]), name


def test_resume_path_continues_another_runs_grpo_checkpoint_with_its_reference(
    tmp_path, cache, four_step_run
):
    out = tmp_path / "fresh"
    checkpoint = four_step_run / "checkpoints" / "step_6"  # GRPO step 2 of 4
    run_smoke(out, cache, "grpo.steps=4", f"resume={checkpoint}")
    expected = json.loads((four_step_run / "summary.json").read_text())
    # Base and SFT were that run's: not redone, so not evaluated again either.
    assert json.loads((out / "summary.json").read_text()) == {"stages": {"grpo": expected["stages"]["grpo"]}}
    _same_weights(out, four_step_run)  # same steps 7 and 8, against the same KL reference
    assert sorted(p.name for p in (out / "models").iterdir()) == ["grpo"]  # no SFT trained here
    assert [r["step"] for r in _rows(out)] == [7, 8] and not any("sft/loss" in r for r in _rows(out))
    origin = json.loads((out / "run_state.json").read_text())["origin"]
    assert origin == {"checkpoint": str(checkpoint), "reference": str(four_step_run / "models" / "sft")}


def test_resume_path_in_its_own_finished_run_goes_back_there(tmp_path, cache, four_step_run):
    out = tmp_path / "copy"
    shutil.copytree(four_step_run, out, symlinks=True)
    before = _rows(out)
    proc = run_smoke(out, cache, "grpo.steps=4", f"resume={out / 'checkpoints' / 'step_6'}")
    assert "every phase" not in proc.stderr  # it did not silently do nothing
    after = _rows(out)
    assert [r["step"] for r in after] == [r["step"] for r in before] == list(range(9))
    for old, new in zip(before, after, strict=True):  # steps 7 and 8 logged again, once each
        assert new.keys() == old.keys()
        assert new.get("reward/total/mean") == old.get("reward/total/mean")
    assert after[-1]["time"] > before[-1]["time"]
    assert json.loads((out / "summary.json").read_text()) == json.loads(
        (four_step_run / "summary.json").read_text()
    )
    _same_weights(out, four_step_run)


def test_resume_none_starts_afresh_and_deletes_only_the_runs_files(tmp_path, cache, reference_run):
    out = tmp_path / "copy"
    shutil.copytree(reference_run, out, symlinks=True)
    (out / "notes.txt").write_text("mine")
    stale = out / "checkpoints" / "step_99"  # a newer checkpoint resume=auto would take
    shutil.copytree(sorted((out / "checkpoints").glob("step_*"))[-1], stale)
    run_smoke(out, cache, "resume=none")
    assert (out / "notes.txt").read_text() == "mine" and not stale.exists()
    assert json.loads((out / "summary.json").read_text()) == json.loads(
        (reference_run / "summary.json").read_text()
    )
    assert [r["step"] for r in _rows(out)] == [r["step"] for r in _rows(reference_run)]
    _same_weights(out, reference_run)


@pytest.mark.parametrize(
    "kill_point",
    ["mid_grpo", "sft_boundary"],
)
def test_killed_and_resumed_run_matches_uninterrupted(tmp_path, cache, four_step_run, kill_point):
    out = tmp_path / "run"

    def ready() -> bool:
        if kill_point == "mid_grpo":  # sft (4 steps) + 2 grpo steps: the grpo checkpoint at step 6
            return (out / "checkpoints" / "step_6" / "COMPLETE").exists()
        state = out / "run_state.json"
        return state.exists() and "sft" in json.loads(state.read_text())["done"]

    run_until(out, cache, ready, "grpo.steps=4")
    run_smoke(out, cache, "grpo.steps=4", "resume=auto")
    resumed = json.loads((out / "summary.json").read_text())
    expected = json.loads((four_step_run / "summary.json").read_text())
    assert resumed == expected
    _same_weights(out, four_step_run)


@pytest.fixture(scope="module")
def four_step_async_run(tmp_path_factory, cache) -> Path:
    """Uninterrupted, 4 GRPO steps with rollouts one step ahead (max_staleness 1)."""
    out = tmp_path_factory.mktemp("uninterrupted_async")
    run_smoke(out, cache, "grpo.steps=4", "algorithm.max_staleness=1")
    return out


def test_killed_async_run_resumes_with_its_batch_in_flight(tmp_path, cache, four_step_async_run):
    """Killed after the step-6 checkpoint (4 SFT + 2 GRPO steps), which holds the batch of
    GRPO step 2 that version 1 sampled; resumed: the same evaluations and weights."""
    out = tmp_path / "run"
    checkpoint = out / "checkpoints" / "step_6"
    extra = ("grpo.steps=4", "algorithm.max_staleness=1")
    run_until(out, cache, lambda: (checkpoint / "COMPLETE").exists(), *extra)
    inflight = json.loads((checkpoint / "inflight.json").read_text())
    assert [(b["step"], set(b["versions"])) for b in inflight] == [(2, {1})]
    run_smoke(out, cache, *extra, "resume=auto")
    resumed = json.loads((out / "summary.json").read_text())
    assert resumed == json.loads((four_step_async_run / "summary.json").read_text())
    _same_weights(out, four_step_async_run)
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["async/staleness_max"] for r in rows if "async/staleness_max" in r] == [0, 1, 1, 1]


def test_sft_evaluates_midway_every_n_steps(tmp_path, cache):
    """eval.every_n_steps during SFT: the held-out metrics of the weights at steps 2 and 4
    (the stage's end evaluates as always), logged where the sweep report's convergence
    table reads them."""
    out = tmp_path / "midway"
    run_smoke(out, cache, "stages=[sft]", "sft.steps=6", "eval.every_n_steps=2", "eval.base=false")
    rows = _rows(out)
    evaluated = [r["step"] for r in rows if "eval/valid_rate" in r]
    assert evaluated == [2, 4, 6]
    assert (out / "models" / "sft_midway" / "config.json").exists()
    assert (out / "eval" / "sft" / "metrics.json").exists()  # the final one wrote its report
