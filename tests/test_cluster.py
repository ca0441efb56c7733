"""cluster/: the KubeRay and ``ray up`` definitions hold what the 8-GPU recipes ask for.

Each recipe's placement group (``r2dist.runtime.placement``) must fit on the
one GPU worker node (the group is packed onto one node), with the reward
workers beside it; the head schedules nothing.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml

from r2dist.recipes import load_config
from r2dist.runtime.placement import layout

CLUSTER = Path(__file__).resolve().parent.parent / "cluster"
PYPROJECT = CLUSTER.parent / "pyproject.toml"
RECIPES = ["sft_7b", "grpo_7b", "grpo_7b_split", "grpo_7b_async", "sft_3b", "grpo_3b"]


def _load(name: str) -> dict:
    return yaml.safe_load((CLUSTER / name).read_text())


def _ray_pin() -> str:
    return re.search(r'"ray\[[a-z,]+\]==([\d.]+)"', PYPROJECT.read_text()).group(1)


def _kuberay_nodes() -> tuple[dict[str, float], list[dict[str, float]]]:
    """(head, [worker node]) logical resources of the RayCluster."""
    spec = _load("kuberay.yaml")["spec"]
    head = {"CPU": float(spec["headGroupSpec"]["rayStartParams"]["num-cpus"])}
    workers = []
    for group in spec["workerGroupSpecs"]:
        params = group["rayStartParams"]
        limits = group["template"]["spec"]["containers"][0]["resources"]["limits"]
        assert params["num-gpus"] == limits["nvidia.com/gpu"], group["groupName"]
        assert float(params["num-cpus"]) <= float(limits["cpu"]), group["groupName"]
        node = {"CPU": float(params["num-cpus"]), "GPU": float(params["num-gpus"])}
        workers += [node] * int(group["replicas"])
    return head, workers


def _ray_up_nodes() -> tuple[dict[str, float], list[dict[str, float]]]:
    cfg = _load("ray_up.yaml")
    types = cfg["available_node_types"]
    head = {k: float(v) for k, v in types[cfg["head_node_type"]]["resources"].items()}
    workers = []
    for name, node in types.items():
        if name != cfg["head_node_type"]:
            resources = {k: float(v) for k, v in node["resources"].items()}
            workers += [resources] * int(node["min_workers"])
    assert len(workers) <= cfg["max_workers"]
    return head, workers


@pytest.mark.parametrize("nodes", [_kuberay_nodes, _ray_up_nodes], ids=["kuberay", "ray_up"])
def test_one_head_that_schedules_nothing_and_one_8_gpu_worker(nodes):
    head, workers = nodes()
    assert head.get("CPU") == 0 and not head.get("GPU")
    assert len(workers) == 1 and workers[0]["GPU"] == 8


@pytest.mark.parametrize("recipe", RECIPES)
@pytest.mark.parametrize("nodes", [_kuberay_nodes, _ray_up_nodes], ids=["kuberay", "ray_up"])
def test_the_recipe_fits_on_the_gpu_worker(nodes, recipe):
    cfg = load_config(recipe, [])
    assert cfg.runtime == "ray"
    _, (worker,) = nodes()
    plan = layout(cfg)
    k, r = cfg.learner.num_ranks, cfg.rollout.num_workers
    gpus = k * cfg.ray.num_gpus_per_learner + r * cfg.ray.num_gpus_per_rollout
    assert plan.total("GPU") == pytest.approx(gpus) and gpus <= worker["GPU"]
    cpus = plan.total("CPU") + cfg.reward.num_workers * cfg.ray.num_cpus_per_reward
    assert cpus <= worker["CPU"]
    for bundle in plan.bundles:  # one GPU never serves two bundles
        assert bundle.get("GPU", 0) <= 1 and bundle.get("GPU", 0) in (0, 0.5, 1)


def test_images_and_versions_match_the_ray_pin():
    pin = _ray_pin()
    assert _load("kuberay.yaml")["spec"]["rayVersion"] == pin
    images = re.findall(r"image: (\S+)", (CLUSTER / "kuberay.yaml").read_text())
    images += [_load("ray_up.yaml")["docker"]["image"]]
    assert images and all(pin in image for image in images)


def test_runtime_env_ships_the_checkout_and_keeps_data_out():
    env = _load("runtime_env.yaml")
    assert env["working_dir"] == "."
    assert {"outputs/", "data/"} <= set(env["excludes"])
    assert all(isinstance(v, str) for v in env["env_vars"].values())
