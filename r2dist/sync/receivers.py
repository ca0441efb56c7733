"""The engine side of the CPU backends: what an HF engine loads a sync from.

``receiver_for(init_info, device_key)`` builds the receiver the sender's
``init_weight_transfer_engine`` call names; ``receive(update_info, version,
current)`` returns (name, tensor) pairs to load, valid until the next call.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol

import torch

from r2dist.sync.broadcast import Inbox, SyncGroup, pull_weights
from r2dist.sync.buckets import BucketSpec, unpack
from r2dist.sync.shared_memory import open_handle


class Receiver(Protocol):
    def receive(
        self, update_info: Mapping[str, Any], version: int, current: int
    ) -> list[tuple[str, torch.Tensor]]: ...


class BroadcastReceiver:
    """A member of rank 0's gloo broadcast group (its rank is the client's offset)."""

    def __init__(self, init_info: Mapping[str, Any]):
        self.group = SyncGroup(
            init_info["master_address"],
            int(init_info["master_port"]),
            int(init_info["rank_offset"]),
            int(init_info["world_size"]),
            "gloo",
            float(init_info["timeout_s"]),
        )
        self.inbox = Inbox()  # receive buffers, reused by every sync

    def receive(self, update_info, version, current):
        if int(update_info["version"]) != version:
            raise RuntimeError(
                f"sync announced as version {version} sends version {update_info['version']}"
            )
        plan = [BucketSpec.from_plain(p) for p in update_info["plan"]]
        return list(pull_weights(self.group, plan, version, current, self.inbox).items())


class SharedMemoryReceiver:
    """Loads the bucket copy of the learner rank on this engine's device."""

    def __init__(self, device_key: int):
        self.device_key = device_key

    def receive(self, update_info, version, current):
        spec = BucketSpec.from_plain(update_info["bucket"])
        return unpack(spec, open_handle(own_handle(update_info, self.device_key)))


def own_handle(update_info: Mapping[str, Any], device_key: int) -> list:
    """The handle of the learner rank's copy on this engine's device (bundle ``device_key``)."""
    handles = update_info["handles"]
    if device_key not in handles:
        raise RuntimeError(
            f"no learner rank shares this engine's placement bundle {device_key} "
            f"(the sync carries {sorted(handles)}): a handle backend needs a learner "
            "rank beside every engine"
        )
    return handles[device_key]


def receiver_for(init_info: Mapping[str, Any], device_key: int) -> Receiver:
    backend = init_info.get("backend")
    if backend == "broadcast":
        return BroadcastReceiver(init_info)
    if backend == "shm":
        return SharedMemoryReceiver(device_key)
    raise ValueError(f"the HF engine has no '{backend}' weight transfer (broadcast, shm)")
