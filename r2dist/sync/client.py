"""The control plane from learner rank 0 to the rollout actors.

It has the four calls of vLLM's ``VLLMWeightSyncClient`` protocol, so vLLM's
own trainer engines (``nccl``, ``ipc``) drive it unchanged, and r2dist's CPU
senders use the same calls. vLLM ships a Ray client too
(``RayVLLMWeightSyncClient``); this one exists because r2dist's engines are
independent LLM instances, not data-parallel replicas of one: engine j's
workers take ranks ``rank_offset + j * stride`` in a broadcast group (vLLM's
client sends every handle the same offset), and every call carries the weight
version, so an engine can refuse a stale sync before any weight moves.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any


class RolloutClient:
    """Fans each call out to ``actors`` (rollout actor handles) and waits for all."""

    def __init__(self, actors: Sequence[Any], stride: int = 1):
        self.actors = list(actors)
        self.stride = stride  # ranks per engine in a broadcast group (its GPU workers)
        self.version = 0  # set by the sender before each sync

    def _all(self, method: str, *args_per_actor: Sequence[Any]) -> None:
        import ray

        refs = [
            getattr(actor, method).remote(*(args[j] for args in args_per_actor))
            for j, actor in enumerate(self.actors)
        ]
        ray.get(refs)

    def init_weight_transfer_engine(self, init_info: dict[str, Any]) -> None:
        infos = []
        for j in range(len(self.actors)):
            info = dict(init_info)
            if "rank_offset" in info:
                info["rank_offset"] = int(info["rank_offset"]) + j * self.stride
            infos.append(info)
        self._all("init_weight_transfer_engine", infos)

    def start_weight_update(self) -> None:
        self._all("start_weight_update", [self.version] * len(self.actors))

    def update_weights(self, update_info: dict[str, Any] | list[dict[str, Any]]) -> None:
        self._all("update_weights", [update_info] * len(self.actors))

    def finish_weight_update(self, weight_version: str | None = None) -> None:
        """``weight_version`` is vLLM's argument; r2dist stamps its own ``version``."""
        self._all("finish_weight_update", [self.version] * len(self.actors))
