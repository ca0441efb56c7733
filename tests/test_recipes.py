"""Recipes, overrides, their error messages, and the launch CLI's handling of them."""

from __future__ import annotations

import dataclasses
import re
import shlex
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

import r2dist
from r2dist import launch
from r2dist.config import Config
from r2dist.recipes import (
    SWEEPS_DIR,
    RecipeError,
    absolute_paths,
    available_recipes,
    config_to_dict,
    load_config,
    save_config,
)
from r2dist.rewards.terms import TERMS
from r2dist.validate import RANGES, choices

DEFAULT_WEIGHTS = {name: t.weight for name, t in TERMS.items()}  # every term, from the registry
RECIPES = Path(r2dist.__file__).resolve().parent.parent / "recipes"
ALL_YAML = sorted(  # recipes/sweeps/ holds sweep files (tests/test_sweep.py), not recipes
    p for p in RECIPES.rglob("*") if p.suffix in (".yaml", ".yml") and p.parent.name != SWEEPS_DIR
)


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def _error(recipe: str, overrides: Sequence[str] = ()) -> str:
    with pytest.raises(RecipeError) as info:
        load_config(recipe, overrides)
    return str(info.value)


@pytest.fixture
def recipe_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A user recipe directory on $R2DIST_RECIPES."""
    monkeypatch.setenv("R2DIST_RECIPES", str(tmp_path))
    return tmp_path


# --- every recipe in the repo ---------------------------------------------------------------


def test_the_repo_has_the_issue_recipes() -> None:
    names = set(available_recipes())
    expected = {"local", "smoke", "sft_7b", "grpo_7b", "sft_3b", "grpo_3b", "released_reward"}
    assert expected <= names
    assert len(ALL_YAML) == len(names)


@pytest.mark.parametrize("path", ALL_YAML, ids=lambda p: p.relative_to(RECIPES).as_posix())
def test_every_recipe_loads_by_path_and_by_name(path: Path) -> None:
    by_path = load_config(str(path))
    assert isinstance(by_path, Config)
    assert load_config(path.relative_to(RECIPES).with_suffix("").as_posix()) == by_path


def _documented_commands() -> list[tuple[str, list[str]]]:
    """Every ``python -m r2dist.launch ...`` line in the recipes' comments."""
    found = []
    for path in ALL_YAML:
        for line in path.read_text().splitlines():
            if line.lstrip().startswith("#") and "python -m r2dist.launch" in line:
                args = shlex.split(line.split("python -m r2dist.launch", 1)[1])
                found.append((path.name, args))
    return found


@pytest.mark.parametrize("where,args", _documented_commands())
def test_documented_override_lines_are_valid(where: str, args: list[str]) -> None:
    recipe = next(a.partition("=")[2] for a in args if a.startswith("recipe="))
    overrides = [a for a in args if not a.startswith("recipe=")]
    load_config(recipe, [o.replace("=PATH", "=some/dir") for o in overrides])


def test_paper_hyperparameters_of_grpo_7b() -> None:
    cfg = load_config("grpo_7b")
    assert (cfg.rollout.group_size, cfg.algorithm.kl_coef, cfg.algorithm.clip_eps_low) == (
        6,
        0.04,
        0.2,
    )
    assert (cfg.grpo.lr, cfg.grpo.prompts_per_step, cfg.grpo.steps) == (5e-7, 8, 750)
    assert (cfg.rollout.temperature, cfg.rollout.top_p, cfg.rollout.max_new_tokens) == (
        1.0,
        0.95,
        4096,
    )
    assert (cfg.grpo.weight_decay, cfg.grpo.max_grad_norm, cfg.algorithm.kl_clamp) == (
        0.01,
        5.0,
        10.0,
    )
    assert (cfg.runtime, cfg.rollout.engine, cfg.learner.zero_stage, cfg.learner.num_ranks) == (
        "ray",
        "vllm",
        3,
        8,
    )
    assert cfg.stages == ["grpo"] and cfg.model.max_pixels == 401408


def test_3b_recipes_change_only_the_model_and_output() -> None:
    # sft_3b trains the 3B base model; grpo_3b starts from what sft_3b writes.
    starts = {
        "sft": "Qwen/Qwen2.5-VL-3B-Instruct",
        "grpo": str(Path(load_config("sft_3b").output_dir) / "models" / "sft"),
    }
    for stage in ("sft", "grpo"):
        big, small = config_to_dict(load_config(f"{stage}_7b")), load_config(f"{stage}_3b")
        assert small.model.name_or_path == starts[stage]
        small_dict = config_to_dict(small)
        changed = {k for k in big if big[k] != small_dict[k]}
        assert changed == {"model", "output_dir"}


def test_smoke_extends_local() -> None:
    local, smoke = load_config("local"), load_config("smoke")
    assert (smoke.sft.steps, smoke.grpo.steps, smoke.eval.num_samples) == (4, 2, 8)
    assert smoke.data.prompt_style == local.data.prompt_style == "brief"
    # Inherited where smoke says nothing; its own shorter rollouts where it does.
    assert smoke.rollout.temperature == local.rollout.temperature
    assert (smoke.rollout.group_size, smoke.rollout.max_new_tokens) == (4, 48)
    assert (smoke.learner.backend, local.learner.backend) == ("deepspeed", "torch")


def test_choices_and_ranges_name_real_keys_and_admit_the_defaults() -> None:
    cfg = Config()
    for key, allowed in choices().items():
        value = cfg
        for part in key.split("."):
            value = getattr(value, part)
        for item in value if isinstance(value, list) else [value]:
            assert item in allowed, key
    for key, rule in RANGES.items():
        value = cfg
        for part in key.split("."):
            value = getattr(value, part)
        assert rule.test(value), key


# --- extends and overrides --------------------------------------------------------------------


def test_empty_recipe_gives_the_schema_defaults(recipe_dir: Path) -> None:
    _write(recipe_dir / "empty.yaml", "")
    # The defaults, with their local paths (output_dir, data.cache_dir) made absolute
    # and every reward term's default weight written out.
    defaults = absolute_paths(Config())
    reward = dataclasses.replace(defaults.reward, weights=DEFAULT_WEIGHTS)
    assert load_config("empty") == dataclasses.replace(defaults, reward=reward)
    assert load_config("empty").output_dir == str(Path.cwd() / Config().output_dir)


def test_extends_chain_in_a_user_directory(recipe_dir: Path) -> None:
    (recipe_dir / "abl").mkdir()
    _write(recipe_dir / "mid.yaml", "extends: smoke\ngrpo:\n  steps: 7\n")
    _write(recipe_dir / "abl" / "top.yaml", "extends: mid\nreward:\n  weights: {tem: 0}\n")
    cfg = load_config("abl/top")
    assert (cfg.grpo.steps, cfg.reward.weights, cfg.sft.steps, cfg.data.decimals) == (
        7,
        DEFAULT_WEIGHTS | {"tem": 0.0},
        4,
        1,
    )
    assert "abl/top" in available_recipes()


def test_extends_a_sibling_file_by_path(tmp_path: Path) -> None:
    _write(tmp_path / "parent.yml", "seed: 3\n")
    child = _write(
        tmp_path / "child.yaml", "extends: parent.yml\nseed: 4\nrollout:\n  top_p: 0.5\n"
    )
    cfg = load_config(str(child))
    assert (cfg.seed, cfg.rollout.top_p) == (4, 0.5)


def test_overrides_of_each_type() -> None:
    cfg = load_config(
        "local",
        [
            "grpo.steps=12",
            "grpo.lr=1e-6",  # YAML 1.1 reads this as a string; the float field converts it
            "reward.weights.tem=0",
            "model.name_or_path=Qwen/Qwen2.5-VL-3B-Instruct",
            "stages=[sft]",
            "eval.protocols=[stp3, uniad]",
            "logging.run_name=",
            "output_dir=/tmp/x y",
            "eval.max_new_tokens=${rollout.max_new_tokens}",
            "rollout.max_new_tokens=50",
            "grpo.steps=13",  # the later override wins
        ],
    )
    assert (cfg.grpo.steps, cfg.grpo.lr, cfg.reward.weights["tem"]) == (13, 1e-6, 0.0)
    assert cfg.model.name_or_path == "Qwen/Qwen2.5-VL-3B-Instruct"
    assert (cfg.stages, cfg.eval.protocols) == (["sft"], ["stp3", "uniad"])
    assert (cfg.logging.run_name, cfg.output_dir, cfg.eval.max_new_tokens) == ("", "/tmp/x y", 50)


@pytest.mark.parametrize(
    ("override", "new_key"),
    [
        ("reward.use_tem=false", "reward.weights.tem (0 turns the term off)"),
        ("reward.lambda_pos=0.4", "reward.weights.pos"),
    ],
)
def test_a_retired_reward_key_names_its_replacement(override: str, new_key: str) -> None:
    with pytest.raises(RecipeError, match=re.escape(f"was replaced by '{new_key}'")):
        load_config("smoke", [override])


def test_an_unknown_reward_term_names_the_known_ones() -> None:
    known = re.escape(f"known: {', '.join(TERMS)}")
    with pytest.raises(RecipeError, match=f"key 'reward.weights.jerk' in override .*{known}"):
        load_config("smoke", ["reward.weights.jerk=1"])


def test_saved_config_loads_back_to_the_same_config(tmp_path: Path) -> None:
    cfg = load_config("grpo_7b", ["reward.weights.pos=0.4", "stages=[sft, grpo]"])
    save_config(cfg, tmp_path / "run" / "config.yaml")
    assert load_config(str(tmp_path / "run" / "config.yaml")) == cfg
    assert yaml.safe_load((tmp_path / "run" / "config.yaml").read_text()) == dataclasses.asdict(cfg)


@settings(max_examples=25, deadline=None)
@given(
    steps=st.integers(min_value=1, max_value=10**6),
    lr=st.floats(min_value=1e-9, max_value=1.0),
    flag=st.booleans(),
    stages=st.sampled_from([["sft"], ["grpo"], ["sft", "grpo"]]),  # the valid stage lists
)
def test_override_values_arrive_typed(steps: int, lr: float, flag: bool, stages: list[str]) -> None:
    overrides = [
        f"sft.steps={steps}",
        f"sft.lr={lr!r}",
        f"model.freeze_vision={str(flag).lower()}",
        f"stages=[{', '.join(stages)}]",
    ]
    cfg = load_config("local", overrides)
    assert (cfg.sft.steps, cfg.sft.lr, cfg.model.freeze_vision, cfg.stages) == (
        steps,
        lr,
        flag,
        stages,
    )


# --- errors -----------------------------------------------------------------------------------


def test_unknown_key_in_a_file_names_file_and_suggests(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "recipes").mkdir()
    _write(tmp_path / "recipes" / "x.yaml", "extends: local\nalgorithm:\n  kl_coeff: 0.1\n")
    assert _error("recipes/x.yaml") == (
        "unknown key 'algorithm.kl_coeff' in recipes/x.yaml; did you mean 'algorithm.kl_coef'?"
    )


def test_unknown_keys_in_overrides() -> None:
    assert _error("local", ["algorithm.kl_coeff=1"]) == (
        "unknown key 'algorithm.kl_coeff' in override 'algorithm.kl_coeff=1';"
        " did you mean 'algorithm.kl_coef'?"
    )
    assert "did you mean 'algorithm'?" in _error("local", ["algorthm.kl_coef=1"])
    # The right name in the wrong section points to where it lives.
    assert "did you mean 'algorithm.kl_coef'?" in _error("local", ["grpo.kl_coef=1"])
    assert "valid keys: seed, output_dir" in _error("local", ["zzzzzz=1"])


def test_wrong_types_name_key_and_expected_type(tmp_path: Path) -> None:
    assert _error("local", ["grpo.steps=abc"]) == (
        "key 'grpo.steps' in override 'grpo.steps=abc' expects int, got 'abc'"
    )
    assert "key 'grpo.steps' in override 'grpo.steps=1.5' expects int, got 1.5" in _error(
        "local", ["grpo.steps=1.5"]
    )
    assert "key 'stages' in override 'stages=sft' expects list[str], got 'sft'" in _error(
        "local", ["stages=sft"]
    )
    assert "key 'data' in override 'data=5' is a section; got 5" in _error("local", ["data=5"])
    bad = _write(tmp_path / "bad.yaml", "grpo:\n  steps: {a: 1}\n")
    assert f"key 'grpo.steps' in {bad} expects int, got a mapping" in _error(str(bad))


def test_enumerated_values_are_checked() -> None:
    assert _error("local", ["reward.transform=invv"]) == (
        "key 'reward.transform' in override 'reward.transform=invv' must be one of"
        " 'inv', 'exp', 'neg'; got 'invv'; did you mean 'inv'?"
    )
    assert "got 'rl'" in _error("local", ["stages=[sft, rl]"])
    assert "key 'eval.protocols'" in _error("local", ["eval.protocols=[stp4]"])
    assert "key 'runtime' in override 'runtime=slurm'" in _error("local", ["runtime=slurm"])
    assert "must be one of 'hf', 'vllm'" in _error("local", ["rollout.engine=sglang"])


def test_enum_error_names_the_recipe_file_that_set_it(recipe_dir: Path) -> None:
    path = _write(recipe_dir / "enum.yaml", "extends: local\nalgorithm:\n  loss_agg: mean\n")
    assert f"key 'algorithm.loss_agg' in {path}" in _error("enum")


def test_override_without_equals() -> None:
    assert _error("local", ["grpo.steps"]) == "override 'grpo.steps' must have the form key=value"


def test_malformed_yaml_names_file_and_line(tmp_path: Path) -> None:
    bad = _write(tmp_path / "bad.yaml", "seed: 1\ngrpo:\n  steps: [1\n")
    assert _error(str(bad)).startswith(f"malformed YAML in {bad}:")
    dup = _write(tmp_path / "dup.yaml", "seed: 1\nseed: 2\n")
    assert _error(str(dup)).startswith(f"malformed YAML in {dup}:2:")


def test_unknown_recipe_lists_the_available_ones(recipe_dir: Path) -> None:
    message = _error("grpo_7bb")
    assert message.startswith("unknown recipe 'grpo_7bb'; available: ")
    for name in ("grpo_7b", "local", "smoke"):
        assert name in message
    _write(recipe_dir / "orphan.yaml", "extends: nowhere\n")
    assert "unknown recipe 'nowhere' (extended by " in _error("orphan")
    assert "unknown recipe" in _error(str(recipe_dir / "missing.yaml"))


def test_extends_cycle_is_refused(recipe_dir: Path) -> None:
    _write(recipe_dir / "a.yaml", "extends: b\n")
    _write(recipe_dir / "b.yaml", "extends: a\n")
    message = _error("a")
    assert message.startswith("recipe cycle: ") and message.count("a.yaml") == 2


# --- the CLI ----------------------------------------------------------------------------------


def test_cli_bad_key_exits_2_without_traceback() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "r2dist.launch", "recipe=local", "algorithm.kl_coeff=1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip() == (
        "error: unknown key 'algorithm.kl_coeff' in override 'algorithm.kl_coeff=1';"
        " did you mean 'algorithm.kl_coef'?"
    )


def test_cli_needs_a_recipe(capsys: pytest.CaptureFixture[str]) -> None:
    assert launch.main(["grpo.steps=1"]) == 2
    assert capsys.readouterr().err.startswith("error: give exactly one recipe=")
    assert launch.main(["recipe=local", "--fast"]) == 2


def test_cli_help_lists_recipes(capsys: pytest.CaptureFixture[str]) -> None:
    assert launch.main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "usage: python -m r2dist.launch recipe=NAME_OR_PATH" in out
    assert "grpo_7b" in out and "smoke" in out


def test_cli_dry_run_prints_the_resolved_config_and_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out_dir = tmp_path / "run"
    args = ["recipe=smoke", f"output_dir={out_dir}", "grpo.steps=3", "--dry-run"]
    assert launch.main(args) == 0
    printed = capsys.readouterr().out
    assert "steps: 3" in printed and not out_dir.exists()
    saved = _write(tmp_path / "printed.yaml", printed)
    assert load_config(str(saved)) == load_config(
        "smoke", [f"output_dir={out_dir}", "grpo.steps=3"]
    )


def test_the_readme_lists_every_recipe_and_quotes_errors_as_printed():
    readme = (Path(r2dist.__file__).resolve().parents[1] / "README.md").read_text()
    listed = re.search(r"Recipes are YAML files in `recipes/` \(([^)]*)\)", " ".join(readme.split()))
    names = {p.stem for p in (Path(r2dist.__file__).resolve().parents[1] / "recipes").glob("*.yaml")}
    assert set(re.findall(r"`(\w+)`", listed.group(1))) == names
    quoted = re.findall(r"^error: (.*in override '([^']*)'.*)$", readme, re.MULTILINE)
    assert len(quoted) >= 2
    for line, override in quoted:
        assert _error("local", [override]) == line
