"""metrics.jsonl, real offline wandb, the progress bar and the metric keys."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from r2dist.config import Config  # noqa: E402
from r2dist.recipes import config_to_dict  # noqa: E402
from r2dist.tracking import keys  # noqa: E402
from r2dist.tracking.progress import stage_progress  # noqa: E402
from r2dist.tracking.tracker import RUN_ID_FILE, Tracker  # noqa: E402


@pytest.fixture
def offline(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """wandb offline, with all its files kept under tmp_path."""
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    for var in ("WANDB_DIR", "WANDB_CACHE_DIR", "WANDB_CONFIG_DIR", "WANDB_DATA_DIR"):
        monkeypatch.setenv(var, str(tmp_path / "wandb_home"))
    return tmp_path


def _lines(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def _offline_runs(output_dir: Path) -> list[Path]:
    return sorted((output_dir / "wandb").glob("offline-run-*"))


def test_wandb_offline_metrics_image_table_and_resume(offline: Path) -> None:
    out = offline / "run_a"
    cfg = Config()
    with Tracker(cfg.logging, out) as tracker:
        tracker.log({keys.ACTOR_KL: 0.5, keys.reward_mean("pos"): np.float32(0.25)}, step=0)
        tracker.log({keys.ACTOR_KL: float("nan"), "count": np.int64(3)}, step=1)
        fig, ax = plt.subplots()
        ax.plot([0, 1], [0, 2])
        images = tracker.log_images(keys.BEV_PLOTS, [fig], step=1)
        plt.close(fig)
        tracker.log_table(keys.SAMPLES_TABLE, ["text", "reward"], [["<answer>", 0.5]], step=1)
        run_id = tracker.wandb_run.id

    lines = _lines(out / "metrics.jsonl")
    assert [line["step"] for line in lines] == [0, 1]
    assert lines[0]["actor/kl"] == 0.5 and lines[0]["reward/pos/mean"] == 0.25
    assert lines[1]["actor/kl"] is None and lines[1]["count"] == 3  # NaN -> null, ints stay ints
    assert all(isinstance(line["time"], float) for line in lines)
    assert images == [out / "media" / "eval_bev" / "step_000001_0.png"] and images[0].stat().st_size
    assert _lines(out / "tables" / "samples_responses.jsonl") == [
        {"step": 1, "text": "<answer>", "reward": 0.5}
    ]

    (run_dir,) = _offline_runs(out)
    history_file = run_dir / f"run-{run_id}.wandb"  # the run's record log: history and all
    history = history_file.read_bytes()
    assert b"actor/kl" in history and b"reward/pos/mean" in history
    assert list((run_dir / "files" / "media" / "images").rglob("*.png"))
    assert list((run_dir / "files" / "media" / "table").rglob("*.table.json"))
    assert (out / RUN_ID_FILE).read_text().strip() == run_id

    with Tracker(cfg.logging, out) as resumed:  # a resume continues the same run
        assert resumed.wandb_run.id == run_id
        resumed.log({keys.ACTOR_KL: 0.25}, step=0)  # a step logged again merges into its line
    lines = _lines(out / "metrics.jsonl")
    assert [line["step"] for line in lines] == [0, 1]
    assert (lines[0]["actor/kl"], lines[0]["reward/pos/mean"]) == (0.25, 0.25)
    runs = _offline_runs(out)
    assert len(runs) == 2 and all(f"-{run_id}" in run.name for run in runs)
    (resumed_log,) = {*runs[0].glob("*.wandb"), *runs[1].glob("*.wandb")} - {history_file}
    assert resumed_log.name == f"run-{run_id}.wandb" and b"0.25" in resumed_log.read_bytes()


def test_run_name_defaults_to_the_output_dir(offline: Path) -> None:
    cfg = Config()
    with Tracker(cfg.logging, offline / "my_run", config_to_dict(cfg)) as tracker:
        assert tracker.wandb_run.name == "my_run"
        assert tracker.wandb_run.project == "r2dist"
        assert tracker.wandb_run.config["grpo"]["steps"] == cfg.grpo.steps


def test_without_wandb_nothing_imports_it(tmp_path: Path) -> None:
    script = (
        "import sys; from pathlib import Path\n"
        "from r2dist.recipes import load_config\n"
        "from r2dist.tracking.tracker import Tracker\n"
        "cfg = load_config('local', ['logging.wandb=false'])\n"
        f"with Tracker(cfg.logging, Path({str(tmp_path)!r})) as t:\n"
        "    t.log({'a': 1.0}, step=5)\n"
        "    t.log_table('t', ['x'], [[1]], step=5)\n"
        "assert 'wandb' not in sys.modules, 'wandb was imported'\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stderr
    assert _lines(tmp_path / "metrics.jsonl")[0]["a"] == 1.0
    assert not (tmp_path / "wandb").exists() and not (tmp_path / RUN_ID_FILE).exists()


def test_the_tracker_loads_no_recipe_machinery() -> None:
    """A logging leaf: importing it pulls in the schema, not recipe loading or validation."""
    script = (
        "import sys; import r2dist.tracking.tracker\n"
        "loaded = sorted(m for m in sys.modules if m.startswith('r2dist'))\n"
        "assert not {'r2dist.recipes', 'r2dist.validate'} & set(loaded), loaded\n"
    )
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr


def test_a_non_number_metric_names_its_key(tmp_path: Path) -> None:
    cfg = Config()
    cfg.logging.wandb = False
    with Tracker(cfg.logging, tmp_path) as tracker, pytest.raises(TypeError, match="metric 'oops'"):
        tracker.log({"oops": "high"}, step=0)  # type: ignore[dict-item]


def test_progress_bar_shows_step_figures_and_eta(capsys: pytest.CaptureFixture[str]) -> None:
    with stage_progress("grpo", total=4, initial=1) as bar:
        bar.update(reward=0.123456, loss=2.0)
        bar.update(2, reward=0.5, loss=1.5)
        assert bar.n == 4
    err = capsys.readouterr().err
    assert "grpo 4/4" in err and "reward=0.5, loss=1.5" in err
    assert "00:00<00:00" in err  # elapsed < remaining
    with stage_progress("sft", total=2) as bar:
        bar.update(loss=0.123456)
    assert "sft 1/2" in capsys.readouterr().err.split("\r")[-1]
    with stage_progress("sft", total=3, enabled=False) as quiet:
        quiet.update(loss=1.0)
    assert capsys.readouterr().err == ""


def test_metric_keys() -> None:
    assert keys.reward_mean("tem") == "reward/tem/mean"
    assert [keys.timing(p) for p in ("rollout", "sync")] == ["timing_s/rollout", "timing_s/sync"]
    assert keys.eval_key("uniad", "l2_3s") == "eval/uniad/l2_3s"
    with pytest.raises(KeyError, match="reward/x"):
        keys.reward_mean("reward/x")  # a name, not a path
    # docs/gpu.md names the learner's peaks per phase; the old wait names are gone.
    peak = keys.of_phase(keys.PERF_MAX_MEMORY_ALLOCATED_GB, "update")
    assert peak == "perf/max_memory_allocated_gb/update"
    with pytest.raises(KeyError, match="not an identifier"):
        keys.of_phase(keys.PERF_MAX_MEMORY_RESERVED_GB, "a/b")
    with pytest.raises(KeyError, match="unknown timing phase 'rollout_wait'"):
        keys.timing("rollout_wait")


def test_flatten_eval() -> None:
    metrics = {
        "stp3": {"l2_avg": 0.5, "l2_1s": np.float64(0.25), "collision_avg": None},
        "valid_rate": 1,
        "reward": {"total": {"mean": 1.5}},
        "protocol_names": ["stp3"],
        "split": "val",
    }
    assert keys.flatten_eval(metrics) == {
        "eval/stp3/l2_avg": 0.5,
        "eval/stp3/l2_1s": 0.25,
        "eval/valid_rate": 1.0,
        "eval/reward/total/mean": 1.5,
    }
    flat = keys.flatten_eval({"l2": float("nan")}, prefix="eval_sft")
    assert list(flat) == ["eval_sft/l2"] and math.isnan(flat["eval_sft/l2"])
