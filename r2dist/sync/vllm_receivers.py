"""The engine side of r2dist's CPU transfers inside vLLM (loaded by ``sync.vllm_plugin``).

Each engine runs in vLLM's engine-core (worker) process and loads what r2dist's
receivers (``sync.receivers``) return through the model's own ``load_weights``,
inside vLLM's layerwise-reload lifecycle, as vLLM's ``nccl`` engine does. The
update info crosses vLLM's msgpack boundary, so it holds plain types only: the
rollout engine (``rollout.vllm_engine``) adds the version it holds and picks its
own shared-memory handle before the call.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from vllm.distributed.weight_transfer.base import (
    WeightTransferEngine,
    WeightTransferInitInfo,
    WeightTransferUpdateInfo,
)

from r2dist.sync.buckets import BucketSpec, unpack
from r2dist.sync.receivers import BroadcastReceiver
from r2dist.sync.shared_memory import open_handle


class _LayerwiseReload:
    """Start and finish a sync as vLLM's checkpoint-format engines do."""

    model: Any
    model_config: Any

    def start_weight_update(self) -> None:
        from vllm.model_executor.model_loader.reload import initialize_layerwise_reload

        initialize_layerwise_reload(self.model)

    def finish_weight_update(self) -> None:
        from vllm.model_executor.model_loader.reload import finalize_layerwise_reload

        finalize_layerwise_reload(self.model, self.model_config)


@dataclass
class BroadcastInitInfo(WeightTransferInitInfo):
    master_address: str
    master_port: int
    rank_offset: int
    world_size: int
    timeout_s: float
    backend: str = "broadcast"


@dataclass
class BroadcastUpdateInfo(WeightTransferUpdateInfo):
    plan: list = field(default_factory=list)
    version: int = 0
    current: int = 0  # the version this engine holds (set by the rollout engine)


class BroadcastEngine(_LayerwiseReload, WeightTransferEngine[BroadcastInitInfo, BroadcastUpdateInfo]):
    """A member of learner rank 0's gloo broadcast group (``sync.broadcast``)."""

    init_info_cls = BroadcastInitInfo
    update_info_cls = BroadcastUpdateInfo
    receiver: BroadcastReceiver | None = None

    def init_transfer_engine(self, init_info: BroadcastInitInfo) -> None:
        self.receiver = BroadcastReceiver(asdict(init_info))

    def receive_weights(self, update_info: BroadcastUpdateInfo) -> None:
        if self.receiver is None:
            raise RuntimeError("update_weights before init_weight_transfer_engine")
        info = {"plan": update_info.plan, "version": update_info.version}
        self.model.load_weights(self.receiver.receive(info, update_info.version, update_info.current))

    def shutdown(self) -> None:
        self.receiver = None


@dataclass
class SharedMemoryInitInfo(WeightTransferInitInfo):
    backend: str = "shm"


@dataclass
class SharedMemoryUpdateInfo(WeightTransferUpdateInfo):
    bucket: list = field(default_factory=list)
    handle: list = field(default_factory=list)  # [path, nbytes] of this engine's copy


class SharedMemoryEngine(
    _LayerwiseReload, WeightTransferEngine[SharedMemoryInitInfo, SharedMemoryUpdateInfo]
):
    """Loads one bucket from the shared-memory file a handle names (``sync.shared_memory``)."""

    init_info_cls = SharedMemoryInitInfo
    update_info_cls = SharedMemoryUpdateInfo

    def init_transfer_engine(self, init_info: SharedMemoryInitInfo) -> None:
        """Nothing to open: every bucket names its file."""

    def receive_weights(self, update_info: SharedMemoryUpdateInfo) -> None:
        spec = BucketSpec.from_plain(update_info.bucket)
        self.model.load_weights(unpack(spec, open_handle(update_info.handle)))

    def shutdown(self) -> None:
        """Nothing held between buckets."""
