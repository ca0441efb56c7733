"""Where the learner ranks and rollout workers sit: one placement group per run.

One group holds every GPU actor so that ``colocate`` can pair learner rank i
with rollout worker i in one bundle (they share its GPU), and so that the
resources are granted, or refused, once at the start instead of mid-run.
Reward workers are CPU-only and need no placement.

Bundle indices say nothing about nodes: once the group is granted, Ray may
have put bundle 0 and 2 on one node and bundle 1 on another. ``by_node``
reorders the learner ranks and rollout workers so that the ranks of one node
are contiguous (as verl does), which keeps LOCAL_RANK-style assumptions and
NCCL's ring order aligned with the hardware.
"""

from __future__ import annotations

import ipaddress
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from r2dist.config import Config


@dataclass
class Layout:
    """The bundles of the run's placement group and which actor goes in which.

    ``learner_bundles[i]`` is the bundle of learner rank i, ``rollout_bundles[j]``
    that of rollout worker j. ``layout`` gives them in bundle order; once the
    group is granted, ``ray_runtime._reserve`` replaces them by ``by_node``'s
    order (the bundles themselves never change). When colocated, learner rank i
    and rollout worker i share a bundle in either order.

    A rollout worker's bundle holds ``rollout_gpus(cfg)`` GPUs: one vLLM engine
    with ``rollout.tensor_parallel_size`` = k spans k GPUs.
    """

    bundles: list[dict[str, float]]
    learner_bundles: list[int]  # bundle of learner rank i
    rollout_bundles: list[int]  # bundle of rollout worker j

    def total(self, resource: str) -> float:
        return sum(b.get(resource, 0.0) for b in self.bundles)


def _bundle(cpus: float, gpus: float) -> dict[str, float]:
    return {k: v for k, v in (("CPU", cpus), ("GPU", gpus)) if v > 0}


def rollout_gpus(cfg: Config) -> float:
    """GPUs of one rollout worker: ``num_gpus_per_rollout`` per tensor-parallel rank.

    Only vLLM shards an engine over GPUs; the HF engine runs on one device
    whatever ``tensor_parallel_size`` says (as the weight sync assumes).
    """
    tp = cfg.rollout.tensor_parallel_size if cfg.rollout.engine == "vllm" else 1
    return cfg.ray.num_gpus_per_rollout * tp


def _check_colocated_tp(cfg: Config) -> None:
    """Refuse colocate with TP > 1: a bundle per (rank, engine) pair cannot express it.

    An engine of k GPUs would have to sit beside k learner ranks, each on one
    of its GPUs; Ray hands out a fraction of one GPU, never fractions of k, so
    a shared bundle of k x (learner + rollout) GPUs would give the engine
    whole GPUs of its own and stack the learner ranks elsewhere.
    """
    tp = cfg.rollout.tensor_parallel_size
    if cfg.ray.colocate and cfg.rollout.engine == "vllm" and tp > 1:
        raise ValueError(
            f"ray.colocate=true with rollout.tensor_parallel_size={tp}: a colocated bundle pairs "
            "one learner rank with one engine on one GPU, and a tensor-parallel engine spans "
            f"{tp} GPUs. Use the split layout (ray.colocate=false, whole GPUs per learner rank "
            "and per engine GPU, as recipes/grpo_7b_split.yaml) or rollout.tensor_parallel_size=1."
        )


def layout(cfg: Config) -> Layout:
    """The bundles of ``cfg``: ``max(K, R)`` shared ones when colocated, else ``K + R``."""
    r, k, n = cfg.ray, cfg.learner.num_ranks, cfg.rollout.num_workers
    if k < 1 or n < 1:
        raise ValueError(f"learner.num_ranks={k} and rollout.num_workers={n} must be >= 1")
    if cfg.reward.num_workers < 1:
        raise ValueError(f"reward.num_workers={cfg.reward.num_workers} must be >= 1")
    if cfg.rollout.tensor_parallel_size < 1:
        raise ValueError(
            f"rollout.tensor_parallel_size={cfg.rollout.tensor_parallel_size} must be >= 1"
        )
    _check_colocated_tp(cfg)
    learner = (r.num_cpus_per_learner, r.num_gpus_per_learner)
    rollout = (r.num_cpus_per_rollout, rollout_gpus(cfg))
    if r.colocate:
        bundles = [
            _bundle(
                learner[0] * (i < k) + rollout[0] * (i < n),
                learner[1] * (i < k) + rollout[1] * (i < n),
            )
            for i in range(max(k, n))
        ]
        out = Layout(bundles, list(range(k)), list(range(n)))
    else:
        bundles = [_bundle(*learner) for _ in range(k)] + [_bundle(*rollout) for _ in range(n)]
        out = Layout(bundles, list(range(k)), list(range(k, k + n)))
    if any(not b for b in out.bundles):
        raise ValueError(
            "ray.num_cpus_per_* / num_gpus_per_*: every learner rank and rollout worker needs some CPU or GPU"
        )
    return out


# --- ordering by node ---------------------------------------------------------------------------


def _ip_key(ip: str) -> tuple:
    """Numeric order for IP addresses (10.0.0.9 before 10.0.0.10); anything else as text."""
    try:
        address = ipaddress.ip_address(ip)
    except ValueError:
        return (1, 0, ip)
    return (0, address.version, int(address))


def _sorted(bundles: Sequence[int], bundle_ips: Mapping[int, str]) -> list[int]:
    return sorted(bundles, key=lambda b: (_ip_key(bundle_ips[b]), b))


def by_node(plan: Layout, bundle_ips: Mapping[int, str]) -> tuple[list[int], list[int]]:
    """(learner_bundles, rollout_bundles) ordered by (node IP, bundle index).

    ``bundle_ips`` maps every bundle index to the IP of the node it was granted
    on. Bundles shared by a learner rank and a rollout worker (colocate) come
    first and in the same order on both sides, so rank i and worker i stay in
    one bundle; bundles of one role only follow, also by node.
    """
    missing = sorted(set(plan.learner_bundles + plan.rollout_bundles) - set(bundle_ips))
    if missing:
        raise ValueError(f"no node known for bundles {missing}")
    shared = set(plan.learner_bundles) & set(plan.rollout_bundles)
    pairs = _sorted(sorted(shared), bundle_ips)
    learners = pairs + _sorted([b for b in plan.learner_bundles if b not in shared], bundle_ips)
    rollouts = pairs + _sorted([b for b in plan.rollout_bundles if b not in shared], bundle_ips)
    return learners, rollouts


def bundle_node_ips(group) -> dict[int, str]:
    """Bundle index -> node IP of a granted placement group (asks the Ray cluster)."""
    import ray
    from ray.util.placement_group import placement_group_table

    ips = {node["NodeID"]: node["NodeManagerAddress"] for node in ray.nodes()}
    table = placement_group_table(group)["bundles_to_node_id"]
    return {int(bundle): ips[node] for bundle, node in table.items()}
