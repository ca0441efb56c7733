"""Where the learner ranks and rollout workers sit: one placement group per run.

One group holds every GPU actor so that ``colocate`` can pair learner rank i
with rollout worker i in one bundle (they share its GPU), and so that the
resources are granted, or refused, once at the start instead of mid-run.
Reward workers are CPU-only and need no placement.
"""

from __future__ import annotations

from dataclasses import dataclass

from r2dist.config import Config


@dataclass(frozen=True)
class Layout:
    bundles: list[dict[str, float]]
    learner_bundles: list[int]  # bundle of learner rank i
    rollout_bundles: list[int]  # bundle of rollout worker j

    def total(self, resource: str) -> float:
        return sum(b.get(resource, 0.0) for b in self.bundles)


def _bundle(cpus: float, gpus: float) -> dict[str, float]:
    return {k: v for k, v in (("CPU", cpus), ("GPU", gpus)) if v > 0}


def layout(cfg: Config) -> Layout:
    """The bundles of ``cfg``: ``max(K, R)`` shared ones when colocated, else ``K + R``."""
    r, k, n = cfg.ray, cfg.learner.num_ranks, cfg.rollout.num_workers
    if k < 1 or n < 1:
        raise ValueError(f"learner.num_ranks={k} and rollout.num_workers={n} must be >= 1")
    if cfg.reward.num_workers < 1:
        raise ValueError(f"reward.num_workers={cfg.reward.num_workers} must be >= 1")
    learner = (r.num_cpus_per_learner, r.num_gpus_per_learner)
    rollout = (r.num_cpus_per_rollout, r.num_gpus_per_rollout)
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
