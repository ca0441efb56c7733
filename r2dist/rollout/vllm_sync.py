"""Weight updates into vLLM: the worker extension, and CUDA IPC handles.

Two transports:

- NCCL broadcast (learner and vLLM on different GPUs): each vLLM worker joins
  the learner's sync group as one more member of ``r2dist.runtime.weight_sync``'s
  ``SyncGroup`` (its own TCPStore and NCCL process group, outside both sides'
  torch.distributed worlds), so the learner's side is the Ray runtime's
  ``push_weights`` unchanged: buckets of ``r2dist.runtime.buckets``, each after
  its version header.
- CUDA IPC (colocated: learner and vLLM share a GPU, and NCCL cannot put two
  ranks on one device): the sender passes IPC handles of its GPU tensors; the
  worker maps them and loads them, no copy on the way.

Either way the worker loads through vLLM's own ``reload_weights`` (HF names in,
checkpoint format; it resets the encoder and multi-modal caches, whose vision
embeddings came from the old weights). vLLM and the sync group are imported
inside methods only: this module is importable anywhere.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence

import torch

from r2dist.runtime.buckets import (
    BucketReceiver,
    BucketSpec,
    check_version,
    dtype_from_name,
    dtype_name,
)

# The ``worker_extension_cls`` passed to ``vllm.LLM``.
EXTENSION = "r2dist.rollout.vllm_sync.WeightSyncExtension"
SYNC_TIMEOUT_S = 600.0


def ipc_handles(named: Mapping[str, torch.Tensor]) -> list[list]:
    """[name, handle] of each CUDA tensor, in plain types (they travel through vLLM's RPC).

    Keep the tensors alive until the receiver has loaded them.
    """
    from torch.multiprocessing.reductions import reduce_tensor

    torch.cuda.current_stream().synchronize()
    out = []
    for name, t in named.items():
        if t.device.type != "cuda":
            raise ValueError(f"'{name}' is on {t.device}: a CUDA IPC sync sends CUDA tensors")
        # (cls, size, stride, offset, storage_cls, dtype, device, handle, size_bytes,
        #  offset_bytes, requires_grad, ref_handle, ref_offset, event_handle, event_sync)
        a = reduce_tensor(t.detach())[1]
        shape = [list(a[1]), list(a[2]), a[3], dtype_name(a[5])]
        out.append([name, [*shape, *a[6:10], False, *a[11:]]])
    return out


def _rebuild(handle: Sequence, device_index: int) -> torch.Tensor:
    from torch.multiprocessing.reductions import rebuild_cuda_tensor

    size, stride, offset, dtype, _, *storage = handle
    # Same GPU, maybe another index for it in this process: use ours.
    return rebuild_cuda_tensor(
        torch.Tensor,
        size,
        stride,
        offset,
        torch.storage.TypedStorage,
        dtype_from_name(dtype),
        device_index,
        *storage,
    )


# --------------------------------------------------------------------------- vLLM side


class WeightSyncExtension:
    """Mixed into vLLM's GPU worker (``self`` is the worker: device, rank, reload_weights).

    ``_r2_version`` is the version of the weights held; a sync must be newer.
    Call through ``LLM.collective_rpc(name, args=...)``; every worker runs it.
    """

    def init_weight_group(
        self,
        host: str,
        port: int,
        rank_offset: int,
        world_size: int,
        timeout_s: float = SYNC_TIMEOUT_S,
    ) -> int:
        """Join the learner's NCCL sync group as rank ``rank_offset + worker rank``."""
        from r2dist.runtime.weight_sync import SyncGroup

        rank = rank_offset + int(self.rank)
        self._r2_group = None  # leave a previous group first
        self._r2_group = SyncGroup(host, port, rank, world_size, "nccl", timeout_s)
        return rank

    def receive_weights(self, plan: list, version: int) -> int:
        """Receive and load one sync of ``push_weights`` (``plan``: ``as_plain()`` specs); bytes.

        Buckets are loaded as they arrive. A refused sync is drained, leaves the
        weights as they were, and raises.
        """
        specs = [BucketSpec.from_plain(p) for p in plan]
        group = self._r2_group
        rx = BucketReceiver(specs, version, group.broadcast, self._r2_current(), group.device)
        try:
            if rx.problem is None:
                self._r2_reload(rx.tensors())
        finally:
            rx.drain()
        rx.check()
        self._r2_version = version
        return rx.nbytes

    def load_ipc_weights(self, handles: list, version: int, final: bool = True) -> int:
        """Load weights shared by CUDA IPC (``ipc_handles``); returns bytes.

        A sync may come in chunks (a learner gathers its ZeRO-3 shards a group
        at a time); the version counts as loaded after the ``final`` chunk.
        """
        check_version(version, self._r2_current())
        index = self.device.index
        nbytes = 0

        def tensors() -> Iterator[tuple[str, torch.Tensor]]:
            nonlocal nbytes
            for name, handle in handles:
                t = _rebuild(handle, index)
                nbytes += t.numel() * t.element_size()
                yield name, t

        self._r2_reload(tensors())
        if final:
            self._r2_version = version
        return nbytes

    def weight_version(self) -> int:
        return self._r2_current()

    def _r2_current(self) -> int:
        return int(getattr(self, "_r2_version", 0))

    def _r2_reload(self, weights: Iterator[tuple[str, torch.Tensor]]) -> None:
        self.reload_weights(weights_iterator=weights, is_checkpoint_format=True)
        torch.cuda.current_stream().synchronize()
