"""runtime=ray: the same workers as Ray actors, behind proxies with the local methods.

``rollout()``, ``reward()`` and ``learner()`` return a RolloutGroup, a
RewardPool and a LearnerGroup; the controller (``r2dist.train``) runs
unchanged. One rollout group and one learner group live at a time, as in a
local run, where the previous worker of a role is dropped when the next is
made: asking for a new one shuts the previous one down and frees its bundles.
The reward pool is model-free and lives for the whole run.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Mapping
from pathlib import Path

import ray
from ray.util.placement_group import placement_group, remove_placement_group

from r2dist.config import Config
from r2dist.runtime.learner_group import LearnerGroup
from r2dist.runtime.placement import Layout, bundle_node_ips, by_node, layout
from r2dist.runtime.reward_pool import RewardPool
from r2dist.runtime.rollout_group import RolloutGroup
from r2dist.workers.learner import LearnerSpec

log = logging.getLogger(__name__)


def _reserve(plan: Layout, timeout_s: float):
    """The run's placement group, or an error naming what the cluster lacks.

    Once granted, ``plan``'s learner and rollout bundles are put in node order
    (``placement.by_node``) in place, so that the ranks of one node are contiguous
    whatever bundle indices Ray put where.
    """
    group = placement_group(plan.bundles, strategy="PACK")
    if not group.wait(timeout_s):
        remove_placement_group(group)
        have = ray.cluster_resources()
        raise RuntimeError(
            f"the Ray cluster cannot place the learner and rollout workers within "
            f"ray.placement_timeout_s={timeout_s}: they need {plan.total('CPU'):g} CPUs and "
            f"{plan.total('GPU'):g} GPUs in bundles {plan.bundles}; the cluster has "
            f"{have.get('CPU', 0):g} CPUs and {have.get('GPU', 0):g} GPUs. Lower "
            "ray.num_cpus_per_* / num_gpus_per_*, or start Ray with more (ray start --num-cpus)."
        )
    plan.learner_bundles, plan.rollout_bundles = by_node(plan, bundle_node_ips(group))
    return group


def rehearsal_resources(cfg: Config, plan: Layout) -> dict[str, int]:
    """A rehearsal's private cluster declares what the GPU recipe asks for: its GPUs
    as logical resources, and CPUs enough for every actor (they share this machine's)."""
    cpus = plan.total("CPU") + cfg.reward.num_workers * cfg.ray.num_cpus_per_reward
    return {"num_cpus": math.ceil(cpus), "num_gpus": math.ceil(plan.total("GPU"))}


class RayRuntime:
    """Connects to (or starts) Ray and places the run's workers."""

    def __init__(self, cfg: Config, splits: Mapping[str, str | Path]):
        self.cfg = cfg
        self.splits = {k: str(Path(v).resolve()) for k, v in splits.items()}
        self.layout = layout(cfg)
        self._owns_ray = not ray.is_initialized()
        if self._owns_ray:
            # A private cluster (address=local) lives for this run only: no dashboard,
            # whose processes would take CPU from the workers on a small machine.
            private = cfg.ray.address == "local"
            ray.init(
                address=cfg.ray.address,
                include_dashboard=False if private else None,
                **(rehearsal_resources(cfg, self.layout) if cfg.rehearsal else {}),
            )
        self.placement = _reserve(self.layout, cfg.ray.placement_timeout_s)
        self._rollout: RolloutGroup | None = None
        self._learner: LearnerGroup | None = None
        self._reward: RewardPool | None = None

    def rollout(self, model_path: str | Path) -> RolloutGroup:
        if self._rollout is not None:
            self._rollout.shutdown()
        if self.cfg.rollout.engine == "vllm" and Path(model_path).is_dir():
            from r2dist.rollout.vllm_engine import ensure_full_processor

            # Once, here: R engines starting at once would each write the same files.
            ensure_full_processor(model_path)
        self._rollout = RolloutGroup(
            self.cfg, _abs(model_path), self.splits, self.placement, self.layout.rollout_bundles
        )
        return self._rollout

    def reward(self) -> RewardPool:
        if self._reward is None:
            self._reward = RewardPool(self.cfg, self.splits)
        return self._reward

    def learner(
        self, stage: str, policy_path: str | Path, ref_path: str | Path | None = None
    ) -> LearnerGroup:
        if self._learner is not None:
            self._learner.shutdown()
        learns = LearnerSpec(
            stage, _abs(policy_path), self.splits, _abs(ref_path) if ref_path is not None else None
        )
        self._learner = LearnerGroup(self.cfg, learns, self.placement, self.layout.learner_bundles)
        return self._learner

    def shutdown(self) -> None:
        for group in (self._rollout, self._learner, self._reward):
            if group is not None:
                group.shutdown()
        self._rollout = self._learner = self._reward = None
        if self.placement is not None:
            remove_placement_group(self.placement)
            self.placement = None
        if self._owns_ray:
            ray.shutdown()


def _abs(path: str | Path) -> str:
    """Actors may run in another working directory: local paths go absolute, hub ids stay.

    The config's paths are absolute already (``recipes.absolute_paths``); this covers
    paths built here. ``abspath``, not ``resolve``, as there: symlinks keep their names.
    """
    p = Path(path).expanduser()
    return os.path.abspath(p) if p.exists() else str(path)
