"""The paper's ablations, as the override lines at the bottom of the paper recipes.

Each line must start where the paper's ablation starts (the SFT model, except
"RL without SFT"), change exactly the settings it names (never only repeat a
default), and, for SFT, change what is trained on.
"""

from __future__ import annotations

import dataclasses
import shlex
from pathlib import Path

import pytest

from r2dist.recipes import load_config

RECIPES = Path(__file__).resolve().parents[1] / "recipes"
BASE_MODEL = "Qwen/Qwen2.5-VL-7B-Instruct"


def _ablation_lines(recipe: str) -> list[list[str]]:
    """The overrides of every ``recipe=<recipe> ...`` line after the '# Ablations' /
    '# SFT ablations' comment."""
    text = (RECIPES / f"{recipe}.yaml").read_text()
    tail = text[text.lower().index("ablations") :]
    lines = []
    for line in tail.splitlines():
        if "python -m r2dist.launch" in line:
            args = shlex.split(line.split("python -m r2dist.launch", 1)[1])
            if f"recipe={recipe}" in args:
                lines.append([a for a in args if not a.startswith("recipe=")])
    return lines


def _flat(cfg, prefix: str = "") -> dict:
    out = {}
    for field in dataclasses.fields(cfg):
        value = getattr(cfg, field.name)
        key = f"{prefix}{field.name}"
        if dataclasses.is_dataclass(value):
            out.update(_flat(value, key + "."))
        elif isinstance(value, dict):  # reward.weights
            out.update({f"{key}.{k}": v for k, v in value.items()})
        else:
            out[key] = value
    return out


def _changed(recipe: str, overrides: list[str]) -> dict:
    base, ablated = _flat(load_config(recipe, [])), _flat(load_config(recipe, overrides))
    return {k: ablated[k] for k in base if base[k] != ablated[k] and k != "output_dir"}


GRPO_LINES = _ablation_lines("grpo_7b")
SFT_LINES = _ablation_lines("sft_7b")


def test_every_paper_ablation_has_a_line():
    assert len(GRPO_LINES) == 4 + 1 + 2 + 3 + 1  # terms, weights, beta, G, no SFT
    assert len(SFT_LINES) == 3  # no structure, no reflection, answer only


@pytest.mark.parametrize("overrides", GRPO_LINES, ids=lambda o: " ".join(o))
def test_grpo_ablation_starts_from_sft_and_changes_only_what_it_names(overrides):
    changed = _changed("grpo_7b", overrides)
    named = {o.partition("=")[0] for o in overrides} - {"output_dir"}
    assert changed and set(changed) == named, (changed, named)
    start = load_config("grpo_7b", overrides).model.name_or_path
    if "model.name_or_path" in named:  # RL without SFT
        assert start == BASE_MODEL
    else:
        assert start.endswith("outputs/sft_7b/models/sft")


@pytest.mark.parametrize("overrides", SFT_LINES, ids=lambda o: " ".join(o))
def test_sft_ablation_changes_only_the_chain_style(overrides):
    assert set(_changed("sft_7b", overrides)) == {"data.cot_style"}
