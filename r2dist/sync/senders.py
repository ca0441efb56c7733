"""The learner side of a weight transfer: one sender per learner rank.

Every learner rank builds its sender with ``make_sender`` and calls
``send_weights`` for every sync (rank 0 drives the client; the others join the
ZeRO-3 gathers, and under ``shm`` write their own copies). The GPU backends are
vLLM's trainer engines (``sync.vllm_senders``); the two CPU backends below
follow the same lifecycle, so the controller and the runtime do not tell them
apart.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import torch

from r2dist.sync.broadcast import Staging, SyncGroup, free_endpoint, push_weights
from r2dist.sync.buckets import largest_bucket_bytes, pack
from r2dist.sync.client import RolloutClient
from r2dist.sync.shared_memory import SharedBuffer, buffer_path
from r2dist.sync.source import ModelWeights


class WeightSender(Protocol):
    client: RolloutClient

    def send_weights(self) -> None: ...
    def shutdown(self) -> None: ...


@dataclass(frozen=True)
class SenderSpec:
    """What every rank needs to build its sender for one learner group and engine set."""

    backend: str  # broadcast | shm | nccl | ipc
    rank: int  # this learner rank
    world_size: int  # learner ranks
    device_keys: tuple[int, ...]  # placement bundle of each learner rank (handle backends)
    num_engines: int
    ranks_per_engine: int  # an engine's GPU workers (tensor parallel size)
    bucket_mb: float
    timeout_s: float
    token: str = ""  # the learner group's id: names its shared-memory files


def make_sender(spec: SenderSpec, model: torch.nn.Module, client: RolloutClient) -> WeightSender:
    source = ModelWeights(model, spec.bucket_mb)
    if spec.backend == "broadcast":
        return BroadcastSender.trainer_init(spec, client, source)
    if spec.backend == "shm":
        return SharedMemorySender.trainer_init(spec, client, source)
    from r2dist.sync.vllm_senders import VLLMSender  # GPU nodes only

    return VLLMSender(spec, client, source)


def _barrier(world_size: int) -> None:
    """All learner ranks (torch.distributed's default group, DeepSpeed's)."""
    if world_size > 1:
        torch.distributed.barrier()


def _concurrently(rpc: Callable[[], None], local: Callable[[], object]) -> None:
    """Run ``rpc`` (an engine call that must overlap a collective) beside ``local``."""
    errors: list[BaseException] = []

    def run() -> None:
        try:
            rpc()
        except BaseException as exc:  # noqa: BLE001 - re-raised below
            errors.append(exc)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    try:
        local()
    finally:
        thread.join()
    if errors:
        raise errors[0]


def _serving(serve: Callable[[], None], rpc: Callable[[], None]) -> None:
    """Run ``serve`` (rank 0's side of a rendezvous) beside ``rpc`` (the engines joining it).

    An ``rpc`` that fails (an engine died) raises at once, since nobody will join: the
    serving thread is left to give up at its store's timeout.
    """
    errors: list[BaseException] = []

    def run() -> None:
        try:
            serve()
        except BaseException as exc:  # noqa: BLE001 - re-raised below
            errors.append(exc)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    rpc()
    thread.join()
    if errors:
        raise errors[0]


class BroadcastSender:
    """``broadcast``: rank 0 broadcasts each gathered bucket to every engine over gloo."""

    def __init__(self, spec: SenderSpec, client: RolloutClient, source: ModelWeights):
        self.spec, self.client, self.source = spec, client, source
        self.group: SyncGroup | None = None
        self.staging = Staging()  # rank 0's send buffers, reused by every sync

    @classmethod
    def trainer_init(cls, spec: SenderSpec, client: RolloutClient, source: ModelWeights):
        sender = cls(spec, client, source)
        if spec.rank != 0:
            return sender
        host, port = free_endpoint()
        size = 1 + spec.num_engines * spec.ranks_per_engine
        info = {
            "backend": "broadcast",
            "master_address": host,
            "master_port": port,
            "rank_offset": 1,
            "world_size": size,
            "timeout_s": spec.timeout_s,
        }

        def join() -> None:
            sender.group = SyncGroup(host, port, 0, size, "gloo", spec.timeout_s)

        # The engines join the group while rank 0 serves its store.
        _serving(join, lambda: client.init_weight_transfer_engine(info))
        return sender

    def send_weights(self) -> None:
        model, plan = self.source.model, self.source.plan
        if self.spec.rank != 0:
            push_weights(model, plan, 0, None)
            return
        version = self.client.version
        try:
            self.client.start_weight_update()
        except BaseException:
            push_weights(model, plan, version, None)  # the other ranks' gathers wait for ours
            raise
        update = {"plan": [s.as_plain() for s in plan], "version": version}
        _concurrently(
            lambda: self.client.update_weights(update),
            lambda: push_weights(model, plan, version, self.group, self.staging),
        )
        self.client.finish_weight_update()

    def shutdown(self) -> None:
        self.group = None


class SharedMemorySender:
    """``shm``: every rank writes its gathered bucket to its own shared-memory file;
    rank 0 sends all the handles, and each engine loads the one of its device.

    The chunk loop mirrors vLLM's packed IPC sender: one buffer per rank, reused
    for every bucket, with a barrier before a bucket is announced (all copies are
    written) and after (every engine has loaded it) so no rank overwrites a
    buffer an engine still reads.
    """

    def __init__(self, spec: SenderSpec, client: RolloutClient, source: ModelWeights):
        self.spec, self.client, self.source = spec, client, source
        self.paths = [buffer_path(spec.token, key) for key in spec.device_keys]
        self.buffer = SharedBuffer(self.paths[spec.rank], largest_bucket_bytes(source.plan))

    @classmethod
    def trainer_init(cls, spec: SenderSpec, client: RolloutClient, source: ModelWeights):
        sender = cls(spec, client, source)
        if spec.rank == 0:
            client.init_weight_transfer_engine({"backend": "shm"})
        return sender

    def send_weights(self) -> None:
        rank0 = self.spec.rank == 0
        error: BaseException | None = None
        if rank0:
            try:
                self.client.start_weight_update()
            except BaseException as exc:  # noqa: BLE001 - the barriers below still need us
                error = exc
        for spec, tensors in self.source.iter_buckets():
            self.buffer.write(pack(spec, tensors))
            _barrier(self.spec.world_size)
            if rank0 and error is None:
                handles = {
                    key: [str(path), spec.nbytes]
                    for key, path in zip(self.spec.device_keys, self.paths, strict=True)
                }
                try:
                    self.client.update_weights({"bucket": spec.as_plain(), "handles": handles})
                except BaseException as exc:  # noqa: BLE001 - raised once the gathers are done
                    error = exc
            _barrier(self.spec.world_size)
        if error is not None:
            raise error
        if rank0:
            self.client.finish_weight_update()

    def shutdown(self) -> None:
        self.buffer.close()
