"""Paths that survive a cluster, the 8-GPU recipes' wiring, and placement by node.

Paths: the driver makes every local path of the config absolute once, on
load, so actors in other working directories (``ray job submit``) and on
other nodes read the same files. Placement: bundles are handed to learner
ranks and rollout workers in (node IP, bundle index) order, pure function
first, then on a real one-node Ray cluster.
"""

from __future__ import annotations

import dataclasses
import os
import shlex
from pathlib import Path

import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

from r2dist import launch
from r2dist.config import Config
from r2dist.recipes import absolute_paths, load_config, save_config
from r2dist.runtime.placement import Layout, by_node, layout, rollout_gpus

CLUSTER = Path(__file__).resolve().parent.parent / "cluster"

# --- paths ------------------------------------------------------------------------------------


@pytest.fixture
def elsewhere(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A launch directory that is not the repository."""
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_local_paths_are_absolute_from_the_launch_directory(elsewhere: Path) -> None:
    cfg = load_config(
        "local",
        [
            "output_dir=runs/a",
            "data.source=disk",
            "data.train_path=data/train",
            "data.eval_path=~/val",
            "resume=runs/a/checkpoints/step_4",
        ],
    )
    assert cfg.output_dir == str(elsewhere / "runs" / "a")
    assert cfg.data.train_path == str(elsewhere / "data" / "train")
    assert cfg.data.eval_path == os.path.join(os.path.expanduser("~"), "val")
    assert cfg.resume == str(elsewhere / "runs" / "a" / "checkpoints" / "step_4")
    # data.cache_dir is read for generated sets only (r2dist.validate.INERT)
    cached = load_config("local", ["data.cache_dir=../cache"])
    assert cached.data.cache_dir == str(elsewhere.parent / "cache")


def test_the_default_cache_dir_has_its_home_expanded(elsewhere: Path) -> None:
    cfg = load_config("local")
    assert cfg.data.cache_dir == os.path.join(os.path.expanduser("~"), ".cache", "r2dist", "data")
    assert "~" not in cfg.data.cache_dir


@pytest.mark.parametrize("word", ["auto", "none", ""])
def test_resume_words_and_empty_paths_stay(elsewhere: Path, word: str) -> None:
    # (load_config refuses an empty output_dir: tests/test_guard_rails.py)
    cfg = absolute_paths(Config(output_dir="", resume=word))
    assert (cfg.resume, cfg.output_dir, cfg.data.train_path) == (word, "", "")


@pytest.mark.parametrize(
    "name,expected",
    [
        ("Qwen/Qwen2.5-VL-7B-Instruct", "Qwen/Qwen2.5-VL-7B-Instruct"),  # a hub id
        ("tiny", "tiny"),  # the built-in random model
        ("./models/sft", "{cwd}/models/sft"),
        ("../models/sft", "{parent}/models/sft"),
        ("~/models/sft", "{home}/models/sft"),
        ("/abs/models/sft", "/abs/models/sft"),
        ("mine/model", "{cwd}/mine/model"),  # exists here (made below): a local directory
    ],
)
def test_model_paths_go_absolute_and_hub_ids_stay(
    elsewhere: Path, name: str, expected: str
) -> None:
    (elsewhere / "mine" / "model").mkdir(parents=True)
    want = expected.format(cwd=elsewhere, parent=elsewhere.parent, home=os.path.expanduser("~"))
    assert load_config("local", [f"model.name_or_path={name}"]).model.name_or_path == want


def test_absolute_paths_is_idempotent_and_takes_an_explicit_directory(tmp_path: Path) -> None:
    cfg = Config(output_dir="out", resume="ck/step_1")
    once = absolute_paths(cfg, tmp_path)
    assert once.output_dir == str(tmp_path / "out") and once.resume == str(tmp_path / "ck/step_1")
    assert absolute_paths(once, tmp_path / "other") == once
    assert cfg.output_dir == "out"  # the input is left as it was


def test_a_saved_config_loads_to_the_same_paths_from_another_directory(
    elsewhere: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cfg = load_config("grpo_7b", ["output_dir=runs/g"])
    save_config(cfg, elsewhere / "runs" / "g" / "config.yaml")
    (elsewhere / "far").mkdir()
    monkeypatch.chdir(elsewhere / "far")
    assert load_config(str(elsewhere / "runs" / "g" / "config.yaml")) == cfg


def test_dry_run_shows_absolute_paths_and_writes_nothing(
    elsewhere: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["recipe=smoke", "output_dir=rel/run", "data.cache_dir=rel/cache", "--dry-run"]
    assert launch.main(args) == 0
    printed = yaml.safe_load(capsys.readouterr().out)
    assert printed["output_dir"] == str(elsewhere / "rel" / "run")
    assert printed["data"]["cache_dir"] == str(elsewhere / "rel" / "cache")
    assert not (elsewhere / "rel").exists()  # a dry run writes nothing


# --- the 8-GPU recipes ------------------------------------------------------------------------


@pytest.mark.parametrize("size", ["7b", "3b"])
def test_grpo_starts_from_the_model_sft_writes(size: str) -> None:
    sft, grpo = load_config(f"sft_{size}"), load_config(f"grpo_{size}")
    # pipeline: the SFT stage's final model is RunContext.model_dir("sft") = OUTPUT_DIR/models/sft
    assert grpo.model.name_or_path == str(Path(sft.output_dir) / "models" / "sft")
    assert os.path.isabs(grpo.model.name_or_path)
    base = f"Qwen/Qwen2.5-VL-{size.upper()}-Instruct"
    assert load_config(f"grpo_{size}", [f"model.name_or_path={base}"]).model.name_or_path == base


@pytest.mark.parametrize("recipe", ["sft_7b", "sft_3b"])
def test_sft_evaluates_with_vllm_within_8_gpus(recipe: str) -> None:
    cfg = load_config(recipe)
    assert cfg.eval.enabled and cfg.rollout.engine == "vllm" and cfg.rollout.sleep_when_idle
    assert cfg.rollout.tensor_parallel_size == 1 and cfg.ray.colocate
    assert cfg.rollout.max_new_tokens >= cfg.eval.max_new_tokens
    plan = layout(cfg)
    assert plan.total("GPU") == 8
    assert all(b["GPU"] == 1.0 for b in plan.bundles)  # one rank + one engine per GPU
    assert plan.learner_bundles == plan.rollout_bundles == list(range(8))


def test_grpo_7b_scores_rewards_on_a_pool_of_cpu_workers() -> None:
    cfg = load_config("grpo_7b")
    assert cfg.reward.num_workers == 8 and cfg.ray.num_cpus_per_reward > 0
    answers = cfg.grpo.prompts_per_step * cfg.rollout.group_size
    assert answers % cfg.reward.num_workers == 0  # equal chunks


# --- placement: ordering by node --------------------------------------------------------------


def _cfg(k: int, n: int, **ray) -> Config:
    cfg = Config()
    cfg.learner.num_ranks, cfg.rollout.num_workers = k, n
    cfg.rollout.engine = "vllm"
    cfg.ray = dataclasses.replace(cfg.ray, **ray)
    return cfg


# Two nodes whose bundles Ray interleaved; 10.0.0.9 sorts before 10.0.0.10 (numerically).
A, B = "10.0.0.9", "10.0.0.10"


def _alternating(n: int) -> dict[int, str]:
    return {i: (B if i % 2 == 0 else A) for i in range(n)}


def test_split_layout_ranks_are_contiguous_per_node() -> None:
    plan = layout(_cfg(4, 4, num_gpus_per_learner=1.0, num_gpus_per_rollout=1.0))
    learners, rollouts = by_node(plan, _alternating(8))
    assert learners == [1, 3, 0, 2]  # ranks 0, 1 on node A; 2, 3 on node B
    assert rollouts == [5, 7, 4, 6]


def test_colocated_pairs_stay_in_one_bundle() -> None:
    plan = layout(_cfg(4, 4, colocate=True, num_gpus_per_learner=0.5, num_gpus_per_rollout=0.5))
    learners, rollouts = by_node(plan, _alternating(4))
    assert learners == rollouts == [1, 3, 0, 2]


def test_colocated_with_more_workers_than_ranks() -> None:
    plan = layout(_cfg(2, 3, colocate=True, num_gpus_per_learner=0.5, num_gpus_per_rollout=0.5))
    learners, rollouts = by_node(plan, {0: B, 1: A, 2: A})
    assert learners == [1, 0]
    assert rollouts == [1, 0, 2]  # the shared bundles first, in the learners' order


def test_one_node_keeps_the_bundle_order() -> None:
    plan = layout(_cfg(2, 3))
    assert by_node(plan, dict.fromkeys(range(5), "127.0.0.1")) == ([0, 1], [2, 3, 4])


def test_a_bundle_without_a_node_is_an_error() -> None:
    with pytest.raises(ValueError, match=r"no node known for bundles \[4\]"):
        by_node(layout(_cfg(2, 3)), {i: A for i in range(4)})


@given(
    st.integers(1, 6),
    st.integers(1, 6),
    st.booleans(),
    st.lists(st.sampled_from(["10.0.0.9", "10.0.0.10", "10.0.1.2"]), min_size=12, max_size=12),
)
def test_by_node_is_a_reordering_that_groups_nodes(k, n, colocate, nodes) -> None:
    plan = layout(_cfg(k, n, colocate=colocate))
    ips = {b: nodes[b] for b in range(len(plan.bundles))}
    learners, rollouts = by_node(plan, ips)
    assert sorted(learners) == sorted(plan.learner_bundles)
    assert sorted(rollouts) == sorted(plan.rollout_bundles)
    for i in range(min(k, n) if colocate else 0):
        assert learners[i] == rollouts[i]
    if not colocate or k == n:  # one role per bundle, or every bundle a pair: fully grouped
        for order in (learners, rollouts):
            assert _grouped([ips[b] for b in order])


def _grouped(hosts: list[str]) -> bool:
    """Each host's entries are contiguous: no host comes back after another."""
    runs = [h for i, h in enumerate(hosts) if i == 0 or hosts[i - 1] != h]
    return len(runs) == len(set(runs))


# --- placement: tensor parallelism ------------------------------------------------------------


def test_a_tensor_parallel_engine_gets_its_gpus() -> None:
    cfg = _cfg(4, 2, num_gpus_per_learner=1.0, num_gpus_per_rollout=1.0)
    cfg.rollout.tensor_parallel_size = 2
    plan = layout(cfg)
    assert rollout_gpus(cfg) == 2.0
    assert [plan.bundles[b]["GPU"] for b in plan.rollout_bundles] == [2.0, 2.0]
    assert plan.total("GPU") == 4 + 2 * 2


def test_the_hf_engine_ignores_tensor_parallelism() -> None:
    cfg = _cfg(1, 2, num_gpus_per_rollout=1.0)
    cfg.rollout.engine, cfg.rollout.tensor_parallel_size = "hf", 2
    assert rollout_gpus(cfg) == 1.0 and layout(cfg).total("GPU") == 2


def test_colocate_with_tensor_parallelism_is_refused() -> None:
    cfg = load_config("grpo_7b", ["rollout.tensor_parallel_size=2", "rollout.num_workers=4"])
    with pytest.raises(ValueError, match="tensor_parallel_size=2.*split layout"):
        layout(cfg)
    split = load_config(
        "grpo_7b_split", ["rollout.tensor_parallel_size=2", "rollout.num_workers=2"]
    )
    assert layout(split).total("GPU") == 4 + 2 * 2


# --- placement on a real (one-node) Ray cluster -----------------------------------------------


@pytest.fixture(scope="module")
def ray_cluster():
    ray = pytest.importorskip("ray")
    ray.init(address="local", num_cpus=2, include_dashboard=False)
    yield ray
    ray.shutdown()


def _small_plan() -> Layout:
    return layout(_cfg(2, 2, num_cpus_per_learner=0.5, num_cpus_per_rollout=0.5))


def test_bundle_node_ips_names_the_node_of_every_bundle(ray_cluster) -> None:
    from ray.util.placement_group import placement_group, remove_placement_group

    from r2dist.runtime.placement import bundle_node_ips

    plan = _small_plan()
    group = placement_group(plan.bundles, strategy="PACK")
    try:
        assert group.wait(60)
        ip = ray_cluster.util.get_node_ip_address()
        assert bundle_node_ips(group) == dict.fromkeys(range(4), ip)
    finally:
        remove_placement_group(group)


def test_reserve_orders_the_plan_by_node(ray_cluster, monkeypatch: pytest.MonkeyPatch) -> None:
    from ray.util.placement_group import remove_placement_group

    from r2dist.runtime import placement, ray_runtime

    seen = {}

    def two_nodes(group):  # the real lookup, then bundles 0 and 2 moved to a second node
        real = placement.bundle_node_ips(group)
        seen.update(real)
        return {b: (B if b % 2 == 0 else A) for b in real}

    monkeypatch.setattr(ray_runtime, "bundle_node_ips", two_nodes)
    plan = _small_plan()
    group = ray_runtime._reserve(plan, 60)
    try:
        assert sorted(seen) == [0, 1, 2, 3]
        assert (plan.learner_bundles, plan.rollout_bundles) == ([1, 0], [3, 2])
    finally:
        remove_placement_group(group)


# --- cluster files: shared storage, auth, the documented submissions ---------------------------


def _cluster_yaml(name: str) -> dict:
    return yaml.safe_load((CLUSTER / name).read_text())


def _launch_commands(path: Path) -> list[list[str]]:
    """Every ``python -m r2dist.launch ...`` in a file's comments or code blocks, continuations joined."""
    lines = [line.strip().lstrip("#").strip() for line in path.read_text().splitlines()]
    joined, current = [], ""
    for line in lines:
        current += line[:-1] + " " if line.endswith("\\") else line
        if not line.endswith("\\"):
            joined.append(current)
            current = ""
    marker = "python -m r2dist.launch"
    return [shlex.split(j.split(marker, 1)[1]) for j in joined if marker in j]


@pytest.mark.parametrize("name", ["kuberay.yaml", "ray_up.yaml", "README.md"])
def test_documented_submissions_name_shared_paths(name: str) -> None:
    commands = _launch_commands(CLUSTER / name)
    recipes = {a.partition("=")[2] for args in commands for a in args if a.startswith("recipe=")}
    assert {"sft_7b", "grpo_7b"} <= recipes
    for args in commands:
        recipe = next(a.partition("=")[2] for a in args if a.startswith("recipe="))
        cfg = load_config(recipe, [a for a in args if not a.startswith("recipe=")])
        paths = [cfg.output_dir, cfg.data.train_path, cfg.data.eval_path]
        if recipe.startswith("grpo"):
            paths.append(cfg.model.name_or_path)
        assert all(p.startswith("/data/") for p in paths), (name, args)


def _env(container: dict) -> dict:
    return {e["name"]: e.get("value", e.get("valueFrom")) for e in container.get("env", [])}


def test_kuberay_head_and_workers_share_auth_and_storage() -> None:
    spec = _cluster_yaml("kuberay.yaml")["spec"]
    pods = [spec["headGroupSpec"]["template"]["spec"]]
    pods += [g["template"]["spec"] for g in spec["workerGroupSpecs"]]
    auth = {
        (_env(p["containers"][0])["RAY_AUTH_MODE"], str(_env(p["containers"][0])["RAY_AUTH_TOKEN"]))
        for p in pods
    }
    assert len(auth) == 1 and next(iter(auth))[0] == "token"
    for pod in pods:
        mounts = {m["mountPath"]: m["name"] for m in pod["containers"][0]["volumeMounts"]}
        claims = {
            v["name"]: v.get("persistentVolumeClaim", {}).get("claimName") for v in pod["volumes"]
        }
        assert claims[mounts["/data"]] == "r2dist-data"


def test_ray_up_mounts_shared_storage_and_keeps_the_dashboard_local() -> None:
    cfg = _cluster_yaml("ray_up.yaml")
    assert cfg["auth_mode"] == "token"
    assert "-v /data:/data" in cfg["docker"]["run_options"]
    assert any(
        "mount -t nfs4" in c and c.rstrip().endswith(" /data")
        for c in cfg["initialization_commands"]
    )
    head = " ".join(cfg["head_start_ray_commands"])
    assert "--dashboard-host=127.0.0.1" in head


def test_runtime_env_leaves_wandb_to_the_recipe_and_caches_on_the_shared_volume() -> None:
    env = _cluster_yaml("runtime_env.yaml")["env_vars"]
    assert "WANDB_MODE" not in env
    assert env["HF_HOME"].startswith("/data/")
