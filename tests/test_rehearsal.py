"""The CPU rehearsal of the GPU recipes, and the colocated (handle) weight transfer.

``rehearsal=true`` keeps a recipe's layout and swaps only what a CPU cannot do
(r2dist/rehearsal.py). The end-to-end test runs ``grpo_7b`` itself: 8 ZeRO-3
learner ranks colocated with 8 HF engines on a private Ray cluster of 8
logical GPUs, weights through the ``shm`` transfer (the CPU stand-in for CUDA
IPC), 2 GRPO steps.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import ray
import torch
import yaml
from ray_fixtures import build_world, start_local_ray, tiny_config

from r2dist.recipes import load_config
from r2dist.runtime.ray_runtime import RayRuntime
from r2dist.sync.backends import transfer_backend
from r2dist.sync.shared_memory import SHM_DIR

GPU_RECIPES = ["grpo_7b", "grpo_7b_split", "grpo_7b_async", "grpo_3b", "sft_7b"]


@pytest.mark.parametrize("name", GPU_RECIPES)
def test_rehearsal_keeps_the_layout_and_swaps_what_a_cpu_cannot_do(name):
    real = load_config(name, [])
    rehearsed = load_config(name, ["rehearsal=true"])
    assert rehearsed.learner == real.learner
    assert rehearsed.ray.colocate == real.ray.colocate
    for key in ("num_gpus_per_learner", "num_gpus_per_rollout", "num_cpus_per_learner"):
        assert getattr(rehearsed.ray, key) == getattr(real.ray, key), key
    assert rehearsed.rollout.num_workers == real.rollout.num_workers
    assert rehearsed.reward.num_workers == real.reward.num_workers
    assert (rehearsed.stages, rehearsed.runtime) == (real.stages, real.runtime)
    assert (rehearsed.model.name_or_path, rehearsed.rollout.engine) == ("tiny", "hf")
    assert rehearsed.ray.address == "local" and rehearsed.data.source == "synthetic"
    # The same transfer lifecycle, with the CPU backend for the GPU one.
    cpu_for_gpu = {"ipc": "shm", "nccl": "broadcast"}
    assert transfer_backend(rehearsed) == cpu_for_gpu[transfer_backend(real)]


def test_the_command_line_wins_over_the_rehearsal_layer():
    cfg = load_config("grpo_7b", ["rehearsal=true", "grpo.steps=3", "learner.num_ranks=2"])
    assert (cfg.grpo.steps, cfg.learner.num_ranks) == (3, 2)
    assert load_config("grpo_7b", ["rehearsal=true", "rehearsal=false"]).model.name_or_path != "tiny"


@pytest.fixture(scope="module")
def cluster():
    start_local_ray(num_cpus=8, num_gpus=2)  # GPUs: the colocated layout asks for fractions
    yield
    ray.shutdown()


def test_colocated_transfer_hands_each_engine_its_ranks_copy_exactly(cluster, tmp_path):
    splits, model = build_world(tmp_path)
    cfg = tiny_config(
        tmp_path,
        learner={"num_ranks": 2},
        rollout={"num_workers": 2},
        ray={"address": "local", "colocate": True, "num_gpus_per_learner": 0.5, "num_gpus_per_rollout": 0.5},
    )
    assert transfer_backend(cfg) == "shm"
    before = set(SHM_DIR.glob("r2dist-*"))
    runtime = RayRuntime(cfg, splits)
    try:
        learner = runtime.learner("sft", model)
        rollout = runtime.rollout(model)
        learner.sft_step("train", ["s0", "s1", "s2", "s3"])
        assert rollout.load_weights(learner.sync_source(), version=1) == 1
        expected = learner.full_state_dict()
        for worker in (0, 1):
            got = rollout.engine_weights(worker)
            assert all(torch.equal(got[k], v) for k, v in expected.items()), worker
        learner.sft_step("train", ["s1", "s2", "s3", "s4"])  # the buffers are reused
        rollout.load_weights(learner.sync_source(), version=2)
        expected = learner.full_state_dict()
        got = rollout.engine_weights(1)
        assert all(torch.equal(got[k], v) for k, v in expected.items())
        assert ray.get(rollout.actors[1].ping.remote()) == 2
    finally:
        runtime.shutdown()
    assert set(SHM_DIR.glob("r2dist-*")) == before  # the ranks removed their files


@pytest.mark.slow
def test_grpo_7b_rehearsal_runs_two_steps_with_8_learner_ranks(tmp_path):
    out = tmp_path / "grpo_7b"
    before = set(SHM_DIR.glob("r2dist-*"))
    proc = subprocess.run(
        [sys.executable, "-m", "r2dist.launch", "recipe=grpo_7b", "rehearsal=true", f"output_dir={out}"],
        capture_output=True, text=True, timeout=1500, cwd=Path(__file__).parents[1],
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    config = yaml.safe_load((out / "config.yaml").read_text())
    assert config["learner"]["num_ranks"] == 8 and config["learner"]["zero_stage"] == 3
    assert config["rollout"]["num_workers"] == 8 and config["ray"]["colocate"] is True
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["stages"]) == {"base", "grpo"}
    steps = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    synced = [row["step"] for row in steps if "timing_s/sync" in row]
    assert synced == [1, 2]
    assert set(SHM_DIR.glob("r2dist-*")) == before
