"""Weight updates into vLLM: the worker extension and the learner's sending side.

Two transports, one bucket layout (``r2dist.runtime.buckets``):

- NCCL broadcast (learner and vLLM on different GPUs): learner rank 0 and every
  vLLM worker join a stateless group of their own (vLLM's
  ``StatelessProcessGroup`` + ``PyNcclCommunicator``, independent of both sides'
  torch.distributed worlds); rank 0 broadcasts header + payload per bucket.
- CUDA IPC (colocated: learner and vLLM share a GPU, where NCCL cannot have two
  ranks on one device): the sender packs a bucket on the GPU and passes its IPC
  handle; the worker maps it and loads it without a copy of the bucket.

vLLM is imported inside the methods only: this module is importable anywhere.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch

from r2dist.runtime.buckets import (
    BucketSpec,
    WeightVersionError,
    check_version,
    receive_buckets,
    send_buckets,
    unpack,
)

# The ``worker_extension_cls`` passed to ``vllm.LLM``.
EXTENSION = "r2dist.rollout.vllm_sync.WeightSyncExtension"

_IPC_DEVICE_ARG = 6  # position of the device index in torch's rebuild_cuda_tensor args


def stateless_nccl_group(
    master_addr: str, master_port: int, rank: int, world_size: int, device: torch.device
) -> Any:
    """A PyNccl communicator over a TCP rendezvous at ``master_addr:master_port`` (rank 0 hosts)."""
    from vllm.distributed.device_communicators.pynccl import PyNcclCommunicator
    from vllm.distributed.utils import StatelessProcessGroup

    pg = StatelessProcessGroup.create(
        host=master_addr, port=master_port, rank=rank, world_size=world_size
    )
    return PyNcclCommunicator(pg, device=device)


def _broadcaster(group: Any):
    def broadcast(t: torch.Tensor) -> None:
        group.broadcast(t, src=0, stream=torch.cuda.current_stream())

    return broadcast


# --------------------------------------------------------------------------- learner side


def open_sender_group(master_addr: str, master_port: int, world_size: int, device: torch.device) -> Any:
    """Rank 0 of the weight group; blocks until every vLLM worker has joined."""
    return stateless_nccl_group(master_addr, master_port, 0, world_size, device)


def broadcast_weights(
    group: Any, named: Mapping[str, torch.Tensor], plan: Sequence[BucketSpec], version: int
) -> int:
    """Send one sync over NCCL (the vLLM side runs ``receive_weights`` at the same time)."""
    device = torch.device("cuda", torch.cuda.current_device())
    sent = send_buckets(named, plan, version, _broadcaster(group), device)
    torch.cuda.current_stream().synchronize()
    return sent


def ipc_handle(flat: torch.Tensor) -> tuple:
    """Picklable handle of a CUDA buffer; keep ``flat`` alive until the receiver has loaded it."""
    from torch.multiprocessing.reductions import reduce_tensor

    torch.cuda.current_stream().synchronize()
    _, args = reduce_tensor(flat)
    return args


# --------------------------------------------------------------------------- vLLM side


class WeightSyncExtension:
    """Mixed into vLLM's GPU worker (``self`` is the worker: model_runner, device, rank).

    ``_r2_version`` is the version of the weights held; a sync must be newer.
    Call through ``LLM.collective_rpc(name, args=...)``; every worker runs it.
    """

    def init_weight_group(
        self, master_addr: str, master_port: int, rank_offset: int, world_size: int
    ) -> int:
        """Join the learner's NCCL weight group as rank ``rank_offset + worker rank``."""
        rank = rank_offset + int(getattr(self, "rank", 0))
        self._r2_group = stateless_nccl_group(master_addr, master_port, rank, world_size, self.device)
        return rank

    def receive_weights(self, plan: list, version: int) -> int:
        """Receive one NCCL sync (``plan``: ``BucketSpec.as_plain()`` each); returns bytes."""
        specs = [BucketSpec.from_plain(p) for p in plan]
        got = receive_buckets(
            specs, version, _broadcaster(self._r2_group), self._r2_load, self._r2_current(), self.device
        )
        torch.cuda.current_stream().synchronize()
        self._r2_version = version
        return got

    def load_ipc_bucket(self, plain_spec: list, handle: tuple, version: int) -> int:
        """Load one bucket shared by CUDA IPC; ``commit_weights`` ends the sync."""
        from torch.multiprocessing.reductions import rebuild_cuda_tensor

        check_version(version, self._r2_current())
        spec = BucketSpec.from_plain(plain_spec)
        args = list(handle)
        args[_IPC_DEVICE_ARG] = self.device.index  # same GPU; this process's index for it
        flat = rebuild_cuda_tensor(*args)
        self._r2_load(unpack(spec, flat))
        torch.cuda.current_stream().synchronize()
        return spec.nbytes

    def commit_weights(self, version: int) -> int:
        """Mark the buckets loaded since the last commit as weights of ``version``."""
        check_version(version, self._r2_current())
        self._r2_version = version
        return version

    def weight_version(self) -> int:
        return self._r2_current()

    def _r2_current(self) -> int:
        return int(getattr(self, "_r2_version", 0))

    def _r2_load(self, weights: list[tuple[str, torch.Tensor]]) -> None:
        """HF names in: the model's loader maps them (e.g. model.language_model.* for Qwen2.5-VL)."""
        runner = self.model_runner
        model = runner.get_model() if hasattr(runner, "get_model") else runner.model
        model.load_weights(weights=weights)


__all__ = [
    "EXTENSION",
    "WeightSyncExtension",
    "WeightVersionError",
    "broadcast_weights",
    "ipc_handle",
    "open_sender_group",
]
