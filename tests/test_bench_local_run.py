"""tools/bench_local_run.py end to end on a tiny run: it trains, pairs GRPO with SFT
scene by scene, writes a result file, and the README's renderer reads that file."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

from r2dist import results

TOOLS = Path(__file__).resolve().parents[1] / "tools"


def _load(name: str):
    sys.path.insert(0, str(TOOLS))
    try:
        spec = importlib.util.spec_from_file_location(f"{name}_tool", TOOLS / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(TOOLS))
    return module


def test_a_tiny_local_run_gives_a_result_file_the_readme_renders(tmp_path):
    tool, render = _load("bench_local_run"), _load("render_figures")
    overrides = [
        "sft.steps=2", "grpo.steps=1", "grpo.prompts_per_step=2", "eval.num_samples=4",
        "eval.max_new_tokens=16", "rollout.max_new_tokens=16", "data.synthetic_train=16",
        "data.synthetic_eval=4", f"data.cache_dir={tmp_path / 'data'}", "logging.wandb=false",
    ]  # fmt: skip
    result = tmp_path / "local_run.json"
    argv = ["--out", str(tmp_path / "run"), "--result", str(result)]
    assert tool.main([*argv, *(f"--override={o}" for o in overrides)]) == 0
    doc = results.load(result)
    figures = doc["figures"]
    assert set(figures["stages"]) == {"base", "sft", "grpo"} and figures["wall_s"] > 0
    assert figures["paired_grpo_minus_sft"]["n_both_valid"] <= 4
    text = render.local_run(doc)
    assert "| base (untrained) |" in text and "GRPO − SFT paired scene by scene" in text
