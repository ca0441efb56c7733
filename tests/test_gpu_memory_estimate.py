"""Per-GPU memory of the GPU recipes' layouts (r2dist.gpu_memory_estimate) and the docs' tables."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from r2dist import gpu_memory_estimate as mb
from r2dist.recipes import load_config

ROOT = Path(__file__).resolve().parents[1]


# --- recipes and layouts ---------------------------------------------------------------------

GPU_RECIPES = ("grpo_7b", "grpo_7b_split", "grpo_3b")


@pytest.mark.parametrize("name", GPU_RECIPES)
def test_gpu_recipes_fit_one_8_gpu_node(name: str) -> None:
    cfg = load_config(name)
    assert cfg.rollout.engine == "vllm" and cfg.runtime == "ray"
    layout = mb.Layout.from_config(cfg)
    assert layout.gpus == 8
    ray = cfg.ray
    assert ray.num_gpus_per_rollout == cfg.rollout.tensor_parallel_size * (
        0.5 if ray.colocate else 1.0
    )
    used = (
        cfg.learner.num_ranks * ray.num_gpus_per_learner
        + cfg.rollout.num_workers * ray.num_gpus_per_rollout
    )
    assert used == 8
    if ray.colocate:  # each GPU: one learner rank beside one sleeping engine
        assert ray.num_gpus_per_learner + ray.num_gpus_per_rollout == 1.0
        assert cfg.rollout.sleep_when_idle and cfg.learner.num_ranks == layout.rollout_gpus
    assert cfg.grpo.prompts_per_step % cfg.rollout.num_workers == 0


# --- memory budget ---------------------------------------------------------------------------


def test_kv_cache_bytes_per_token_by_hand() -> None:
    assert mb.QWEN25_VL_7B.kv_bytes_per_token() == 2 * 28 * 4 * 128 * 2 == 57344
    assert mb.QWEN25_VL_3B.kv_bytes_per_token() == 2 * 36 * 2 * 128 * 2 == 36864
    assert mb.QWEN25_VL_7B.kv_bytes_per_token(tensor_parallel=2) == 57344 // 2


def test_zero3_states_are_16_bytes_a_parameter_over_the_ranks() -> None:
    cfg = load_config("grpo_7b")
    lines = mb.learner_lines(
        mb.QWEN25_VL_7B, mb.Layout.from_config(cfg), mb.Workload.from_config(cfg)
    )
    states = sum(
        lines[k]
        for k in (
            "bf16 weights (shard)",
            "bf16 gradients (shard)",
            "fp32 master + Adam m, v (shard)",
        )
    )
    assert states * mb.GIB * 8 == pytest.approx(16 * 8.29e9)
    # 8 prompts x G=6 over 8 engines: 6 sequences of 1536 + 4096 tokens each
    assert mb.kv_needed_gib(
        mb.QWEN25_VL_7B, mb.Layout.from_config(cfg), mb.Workload.from_config(cfg)
    ) == pytest.approx(6 * 5632 * 57344 / mb.GIB)


@pytest.mark.parametrize("name,shape", [(r, s) for r, _, s in mb.DOCUMENTED])
def test_documented_layouts_fit_an_80gb_h100(name: str, shape: mb.ModelShape) -> None:
    b = mb.budget_for_config(load_config(name), shape)
    assert b.problems() == []
    assert b.peak < mb.H100_80GB_GIB < 80


def test_a_layout_that_cannot_fit_is_reported() -> None:
    cfg = load_config("grpo_7b_split", ["learner.num_ranks=2", "grpo.micro_batch_size=2"])
    problems = mb.budget_for_config(cfg, mb.QWEN25_VL_7B).problems()
    assert problems and problems[0].startswith("learner GPU: ")


def test_docs_show_the_budget_tables_the_code_computes() -> None:
    docs = (ROOT / "docs" / "gpu.md").read_text()
    for recipe, title, shape in mb.DOCUMENTED:
        assert mb.markdown(title, mb.budget_for_config(load_config(recipe), shape)) in docs


def test_the_gpu_install_line_is_pyprojects_dependencies_without_torch():
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    docs = (ROOT / "docs" / "gpu.md").read_text()
    line = docs[docs.index('pip install "transformers') : docs.index("pip check")]
    quoted = re.findall(r'"([^"]+)"', line)
    assert quoted == [d for d in deps if not d.startswith("torch==")]
