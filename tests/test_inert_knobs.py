"""Knobs that cannot act under the chosen learner, runtime or engine are refused at load.

Every entry of ``r2dist.validate.INERT`` is tried through the CLI, set away from its
default where nothing reads it (one ``error:`` line naming the key, exit 2), and at its
default or where it does act (it loads). The recipes, rehearsed or not, still load, and
a recipe's value stands where a later layer chose the setting that silences it.
"""

from __future__ import annotations

from pathlib import Path

import pytest

import r2dist
from r2dist import launch
from r2dist.config import Config
from r2dist.recipes import RecipeError, load_config
from r2dist.validate import INERT, lookup

RECIPES = sorted(p.stem for p in (Path(r2dist.__file__).parents[1] / "recipes").glob("*.yaml"))

# Overrides over recipe=smoke (local runtime, DeepSpeed, HF engine, synthetic data, the tiny
# model, KL on, seq-mean-token-mean, synchronous, inv) under which each condition holds,
# and the overrides under which the same knob acts.
HOLDS: dict[str, list[str]] = {
    "with runtime=local": [],
    "with runtime=local and rollout.engine=hf": [],
    "with learner.backend=torch": ["learner.backend=torch"],
    "with rollout.engine=hf": [],
    "with data.source=synthetic": [],
    "with data.source=disk": ["data.source=disk", "data.train_path=/d/t", "data.eval_path=/d/e"],
    "unless model.name_or_path=tiny": ["model.name_or_path=Qwen/Qwen2.5-VL-3B-Instruct"],
    "with algorithm.kl_coef=0": ["algorithm.kl_coef=0"],
    "unless algorithm.loss_agg=seq-mean-token-sum-norm": [],
    "with algorithm.max_staleness=0": [],
    "unless reward.transform=neg": [],
    "with model.dtype=bfloat16": ["model.dtype=bfloat16"],
}
ACTS: dict[str, list[str]] = {
    "with runtime=local": ["runtime=ray"],
    "with runtime=local and rollout.engine=hf": ["runtime=ray"],
    "with learner.backend=torch": [],
    "with rollout.engine=hf": ["rollout.engine=vllm"],
    "with data.source=synthetic": HOLDS["with data.source=disk"],
    "with data.source=disk": [],
    "unless model.name_or_path=tiny": [],
    "with algorithm.kl_coef=0": [],
    "unless algorithm.loss_agg=seq-mean-token-sum-norm": [
        "algorithm.loss_agg=seq-mean-token-sum-norm"
    ],
    "with algorithm.max_staleness=0": ["algorithm.max_staleness=1"],
    "unless reward.transform=neg": ["reward.transform=neg"],
    "with model.dtype=bfloat16": [],
}
# A valid value other than the default, where "default + 1" would not be one.
AWAY = {
    "learner.zero_stage": 1,
    "rollout.gpu_memory_utilization": 0.9,
    "algorithm.kl_estimator": "k1",
    "ray.address": "ray://head:10001",
    "data.train_path": "/d/t",
    "data.eval_path": "/d/e",
    "data.cache_dir": "/d/cache",
    "learner.mixed_precision": "bfloat16",
}


def _away(key: str) -> str:
    """``key=<a valid value other than its default>``."""
    if key in AWAY:
        return f"{key}={AWAY[key]}"
    default = lookup(Config(), key)
    if isinstance(default, bool):
        return f"{key}={str(not default).lower()}"
    return f"{key}={default * 2 if isinstance(default, float) and default else default + 1}"


def cli(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, list[str]]:
    rc = launch.main(["recipe=smoke", *args, "--dry-run"])
    return rc, capsys.readouterr().err.strip().splitlines()


def test_every_condition_has_a_setting_where_it_holds_and_one_where_the_knob_acts() -> None:
    assert {k.condition for k in INERT} == set(HOLDS) == set(ACTS)


@pytest.mark.parametrize("knob", INERT, ids=lambda k: k.key)
def test_a_knob_set_where_nothing_reads_it_is_refused_in_one_line(knob, capsys) -> None:
    override = _away(knob.key)
    rc, lines = cli(capsys, *HOLDS[knob.condition], override)
    assert rc == 2 and len(lines) == 1, lines
    assert lines[0].startswith(f"error: key '{knob.key}' in override '{override}': does nothing ")
    assert knob.condition in lines[0] and knob.why in lines[0]


@pytest.mark.parametrize("knob", INERT, ids=lambda k: k.key)
def test_the_same_knob_at_its_default_or_where_it_acts_loads(knob) -> None:
    # load_config: the CLI's load, without resolving the names (the /d paths are not here)
    default = lookup(Config(), knob.key)
    shown = str(default).lower() if isinstance(default, bool) else default
    load_config("smoke", [*HOLDS[knob.condition], f"{knob.key}={shown}"])
    away = load_config("smoke", [*ACTS[knob.condition], _away(knob.key)])
    assert lookup(away, knob.key) != default


def test_the_issue_s_combination_is_refused_at_its_first_dead_knob(capsys) -> None:
    rc = launch.main(
        [
            "recipe=local",
            "learner.offload_optimizer=true",
            "learner.zero_stage=1",
            "rollout.num_workers=4",
            "reward.num_workers=4",
            "--dry-run",
        ]
    )
    lines = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and lines == [
        "error: key 'rollout.num_workers' in override 'rollout.num_workers=4': does nothing "
        "with runtime=local (one rollout worker runs in-process); got 4, leave it at 1"
    ]


@pytest.mark.parametrize("rehearsal", ["false", "true"])
@pytest.mark.parametrize("recipe", RECIPES)
def test_every_recipe_loads_rehearsed_or_not(recipe: str, rehearsal: str) -> None:
    # load_config: the CLI's load without resolving names (a GPU recipe's data is not here)
    assert load_config(recipe, [f"rehearsal={rehearsal}"]).rehearsal == (rehearsal == "true")


def test_the_command_line_is_one_layer_whatever_the_order(capsys) -> None:
    rc, lines = cli(capsys, "learner.zero_stage=1", "learner.backend=torch")
    assert rc == 2 and lines[0].startswith("error: key 'learner.zero_stage' in override ")


def test_a_recipe_that_sets_a_knob_its_parent_silences_is_refused(tmp_path, capsys) -> None:
    (tmp_path / "mine.yaml").write_text("extends: local\nrollout:\n  num_workers: 4\n")
    rc = launch.main([f"recipe={tmp_path / 'mine.yaml'}", "--dry-run"])
    lines = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and lines[0].startswith("error: key 'rollout.num_workers' in ")
    assert "mine.yaml: does nothing with runtime=local" in lines[0]


def test_a_recipe_s_value_stands_when_a_later_layer_silences_it() -> None:
    """smoke's 32 generated samples, then the command line's data.source=disk: the user
    chose the setting that silences them, so the recipe made no mistake."""
    cfg = load_config("smoke", HOLDS["with data.source=disk"])
    assert (cfg.data.source, cfg.data.synthetic_train) == ("disk", 32)
    with pytest.raises(RecipeError, match="key 'data.synthetic_train' in override"):
        load_config("smoke", [*HOLDS["with data.source=disk"], "data.synthetic_train=16"])
