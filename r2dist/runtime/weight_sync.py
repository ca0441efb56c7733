"""The weight-sync group: learner rank 0 broadcasting buckets to the rollout workers.

The group is stateless: its own TCPStore and process group object, never
torch.distributed's default group (DeepSpeed owns that one on the learner
ranks, and rollout workers have none). gloo on CPU, NCCL on GPU. The bucket
layout and the version headers are ``r2dist.runtime.buckets``'.

Under ZeRO-3 no rank holds a whole parameter, so the sender gathers one
bucket's parameters at a time (a collective over every learner rank: all of
them run ``push_weights``, only rank 0 broadcasts) and memory never holds more
than one gathered bucket. Only parameters travel: buffers are not trained, and
the rollout engine loaded the same ones from the same checkpoint.
"""

from __future__ import annotations

import datetime
import socket
from collections.abc import Sequence

import torch
import torch.distributed as dist

from r2dist.runtime.buckets import BucketSpec, header, pack, plan_buckets, receive_buckets


def _node_ip() -> str:
    import ray

    return ray.util.get_node_ip_address()


def free_endpoint(host: str | None = None) -> tuple[str, int]:
    """This node's address and a free TCP port on it, for a group's store."""
    host = host or _node_ip()
    with socket.socket() as s:
        s.bind((host, 0))
        return host, s.getsockname()[1]


class SyncGroup:
    """One member (``rank`` of ``size``; rank 0 sends) of a broadcast group.

    ``host:port`` is rank 0's store; ``local_ip`` is the address this member's
    gloo connections use (default: this Ray node's).
    """

    def __init__(
        self,
        host: str,
        port: int,
        rank: int,
        size: int,
        backend: str,
        timeout_s: float,
        local_ip: str | None = None,
    ):
        timeout = datetime.timedelta(seconds=timeout_s)
        store = dist.TCPStore(host, port, size, rank == 0, timeout=timeout)
        self.rank, self.size = rank, size
        if backend == "nccl":
            self.device = torch.device("cuda", torch.cuda.current_device())
            self._pg = dist.ProcessGroupNCCL(store, rank, size)
        else:
            self.device = torch.device("cpu")
            options = dist.ProcessGroupGloo._Options()
            options._timeout = timeout
            ip = local_ip or _node_ip()
            options._devices = [dist.ProcessGroupGloo.create_device(hostname=ip)]
            self._pg = dist.ProcessGroupGloo(store, rank, size, options)
        self._store = store  # rank 0 serves it: keep it alive with the group

    def broadcast(self, tensor: torch.Tensor) -> None:
        """In place, from rank 0."""
        options = dist.BroadcastOptions()
        options.rootRank = 0
        self._pg.broadcast([tensor], options).wait()


def parameter_meta(model: torch.nn.Module) -> list[tuple[str, tuple[int, ...], torch.dtype]]:
    """(name, full shape, dtype) of every parameter; ZeRO-3 keeps the full shape in ``ds_shape``."""
    return [
        (name, tuple(getattr(p, "ds_shape", p.shape)), p.dtype)
        for name, p in model.named_parameters()
    ]


def sync_plan(model: torch.nn.Module, bucket_mb: float) -> list[BucketSpec]:
    return plan_buckets(parameter_meta(model), int(bucket_mb * 2**20))


def push_weights(
    model: torch.nn.Module, plan: Sequence[BucketSpec], version: int, group: SyncGroup | None
) -> int:
    """Every learner rank calls this; rank 0 (``group`` set) broadcasts. Returns bytes sent.

    A broadcast error on rank 0 is raised only after the loop, so the other
    ranks' gathers stay in step and nobody hangs.
    """
    params = dict(model.named_parameters())
    error: Exception | None = None
    sent = 0
    for index, spec in enumerate(plan):
        tensors = [params[name] for name in spec.names]
        with _gathered(tensors):
            if group is None or error is not None:
                continue
            try:
                flat = pack(spec, [t.data for t in tensors], group.device)
                group.broadcast(header(version, index, spec.nbytes, group.device))
                group.broadcast(flat)
                sent += spec.nbytes
            except Exception as exc:  # noqa: BLE001 - re-raised once the gathers are done
                error = exc
    if error is not None:
        raise error
    return sent


def _gathered(tensors: list[torch.Tensor]):
    import deepspeed

    partitioned = [t for t in tensors if hasattr(t, "ds_id")]
    return deepspeed.zero.GatheredParameters(
        partitioned, modifier_rank=None, enabled=bool(partitioned)
    )


def pull_weights(
    group: SyncGroup, plan: Sequence[BucketSpec], version: int, current_version: int
) -> dict[str, torch.Tensor]:
    """Receive every bucket of sync ``version``: name -> tensor (views into the buckets)."""
    weights: dict[str, torch.Tensor] = {}
    receive_buckets(plan, version, group.broadcast, weights.update, current_version, group.device)
    return weights
