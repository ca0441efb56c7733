"""tools/bench_grpo_scaling.py's plan and its outputs: an axis at a time around the centre,
every point once, the table's worst point and the plot file (no bench runs here)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

TOOLS = Path(__file__).resolve().parents[1] / "tools"


def _load():
    spec = importlib.util.spec_from_file_location("bench_grpo_scaling_tool", TOOLS / "bench_grpo_scaling.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


tool = _load()


def test_points_vary_one_axis_at_a_time_around_the_centre():
    args = tool.parse_args(["--group", "8,4,16", "--tokens", "64,128,256", "--prompts", "8,4,16"])
    got = [(p.group, p.tokens, p.prompts) for p in tool.points(args)]
    assert got == [(8, 64, 8), (4, 64, 8), (16, 64, 8), (8, 128, 8), (8, 256, 8), (8, 64, 4), (8, 64, 16)]
    # A centre value repeated on its own axis is not run twice.
    args = tool.parse_args(["--group", "8,8", "--tokens", "64", "--prompts", "8"])
    assert len(tool.points(args)) == 1


def _figures(r2dist_s: float, trl_s: float) -> dict:
    return {
        "r2dist_step_s": r2dist_s, "trl_step_s": trl_s, "ratio": round(r2dist_s / trl_s, 3),
        "ratio_ci95": [0.4, 0.7], "pairs": 8, "micro_batch": {"r2dist": 32, "trl": 32},
        "r2dist_phases_s": {}, "trl_phases_s": {},
    }  # fmt: skip


def test_summary_table_and_plot(tmp_path):
    args = tool.parse_args(["--group", "8,16", "--tokens", "64", "--prompts", "8"])
    centre, wide = tool.points(args)
    rows = [tool.summary(centre, _figures(1.0, 2.0)), tool.summary(wide, _figures(2.4, 3.0))]
    assert rows[0]["r2dist_us_per_token"] == round(1e6 / (8 * 64 * 8), 1)
    assert rows[1]["sampled_tokens"] == 16 * 64 * 8
    text = tool.table(rows)
    assert "highest ratio 0.800 at G=16 T=64 P=8" in text
    out = tmp_path / "scaling.png"
    tool.plot(rows, centre, out)
    assert out.read_bytes()[:4] == b"\x89PNG"
