"""The weight-sync group: learner rank 0 broadcasting buckets to the rollout workers.

The group is stateless: its own TCPStore and process group object, never
torch.distributed's default group (DeepSpeed owns that one on the learner
ranks, and rollout workers have none). gloo on CPU, NCCL on GPU. The bucket
layout and the version headers are ``r2dist.sync.buckets``'.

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

from r2dist import faults
from r2dist.sync.buckets import (
    HEADER_LEN,
    BucketSpec,
    WeightVersionError,
    check_version,
    header,
    unpack,
)
from r2dist.sync.source import gathered, named_weights


def _node_ip() -> str:
    import ray

    return ray.util.get_node_ip_address()


_RESERVED: list[socket.socket] = []  # ports handed out by free_endpoint, held by this process


def free_endpoint(host: str | None = None) -> tuple[str, int]:
    """This node's address and a TCP port on it, held for the store this process will serve.

    Closing a probe socket and handing its port out lets any process take the port
    before the store binds it. Instead the port stays bound here (SO_REUSEADDR, never
    listening) for the life of this process, which is the one that serves the store:
    its listener binds beside the reservation, while ``bind(0)`` and outgoing
    connections anywhere else skip the port.
    """
    host = host or _node_ip()
    s = socket.socket()
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    s.bind((host, 0))
    _RESERVED.append(s)
    return host, s.getsockname()[1]


def _take_reserved(port: int) -> socket.socket | None:
    """The socket ``free_endpoint`` holds for ``port`` in this process, no longer held."""
    for held in _RESERVED:
        if held.getsockname()[1] == port:
            _RESERVED.remove(held)
            return held
    return None


def release_endpoint(port: int) -> None:
    """Drop the reservation of ``port``: for a store that a library binds itself."""
    held = _take_reserved(port)
    if held is not None:
        held.close()


def tcp_store(host: str, port: int, size: int, serve: bool, timeout_s: float) -> dist.TCPStore:
    """A TCPStore; the serving side listens on ``host`` alone (not every interface),
    on the port ``free_endpoint`` reserved in this process when it handed it out."""
    timeout = datetime.timedelta(seconds=timeout_s)
    if not serve:
        return dist.TCPStore(host, port, size, False, timeout=timeout)
    listener = _take_reserved(port)
    if listener is None:
        listener = socket.socket()
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind((host, port))
    listener.listen()
    return dist.TCPStore(
        host, port, size, True, timeout=timeout, master_listen_fd=listener.detach()
    )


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
        store = tcp_store(host, port, size, rank == 0, timeout_s)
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
        self.broadcast_async(tensor).wait()

    def broadcast_async(self, tensor: torch.Tensor):
        """Start an in-place broadcast from rank 0; returns its ``Work`` (``.wait()``)."""
        options = dist.BroadcastOptions()
        options.rootRank = 0
        return self._pg.broadcast([tensor], options)


class Staging:
    """Two reusable send buffers: bucket k+1 is packed while bucket k is on the wire,
    and no sync allocates (or page-faults) fresh memory after the first."""

    def __init__(self) -> None:
        self._buffers: list[torch.Tensor | None] = [None, None]
        self._works: list[list] = [[], []]

    def take(self, slot: int, nbytes: int, device: torch.device) -> torch.Tensor:
        """Slot ``slot``'s buffer, once the bucket last sent from it has left."""
        self._drain(slot)
        buf = self._buffers[slot]
        if buf is None or buf.numel() < nbytes or buf.device != device:
            buf = self._buffers[slot] = torch.empty(nbytes, dtype=torch.uint8, device=device)
        return buf[:nbytes]

    def sending(self, slot: int, works: list) -> None:
        self._works[slot] = works

    def wait(self) -> None:
        for slot in (0, 1):
            self._drain(slot)

    def _drain(self, slot: int) -> None:
        works, self._works[slot] = self._works[slot], []
        for work in works:
            work.wait()


def push_weights(
    model: torch.nn.Module,
    plan: Sequence[BucketSpec],
    version: int,
    group: SyncGroup | None,
    staging: Staging | None = None,
) -> int:
    """Every learner rank calls this; rank 0 (``group`` set) broadcasts. Returns bytes sent.

    Rank 0 packs each gathered bucket into a staging buffer and starts its
    broadcast without waiting, so packing the next bucket overlaps the wire.
    A broadcast error is raised only after the loop, so the other ranks'
    gathers stay in step and nobody hangs.
    """
    params = dict(named_weights(model))
    staging = staging or Staging()
    error: Exception | None = None
    sent = 0
    for index, spec in enumerate(plan):
        tensors = [params[name] for name in spec.names]
        with gathered(tensors):
            if group is None or error is not None:
                continue
            try:
                flat = staging.take(index % 2, spec.nbytes, group.device)
                _pack_into(spec, tensors, flat)
                head = header(version, index, spec.nbytes, group.device)
                staging.sending(
                    index % 2, [group.broadcast_async(head), group.broadcast_async(flat)]
                )
                sent += spec.nbytes
            except Exception as exc:  # noqa: BLE001 - re-raised once the gathers are done
                error = exc
    try:
        staging.wait()
    except Exception as exc:  # noqa: BLE001
        error = error or exc
    if error is not None:
        raise error
    return sent


def _pack_into(spec: BucketSpec, tensors: Sequence[torch.Tensor], flat: torch.Tensor) -> None:
    """``buckets.pack`` into an existing buffer (the padding bytes are left as they are)."""
    for name, shape, offset, t in zip(spec.names, spec.shapes, spec.offsets, tensors, strict=True):
        if tuple(t.shape) != shape:
            raise ValueError(f"tensor '{name}' is {list(t.shape)}, the plan says {list(shape)}")
        raw = t.data.detach().contiguous().reshape(-1).view(torch.uint8)
        flat[offset : offset + raw.numel()].copy_(raw)


class Inbox:
    """A receiver's bucket buffers, kept from one sync to the next (same plan, same memory)."""

    def __init__(self) -> None:
        self._key: tuple | None = None
        self._buffers: list[torch.Tensor] = []

    def buffers(self, plan: Sequence[BucketSpec], device: torch.device) -> list[torch.Tensor]:
        key = (tuple(spec.nbytes for spec in plan), device)
        if key != self._key:
            self._buffers = [
                torch.empty(spec.nbytes, dtype=torch.uint8, device=device) for spec in plan
            ]
            self._key = key
        return self._buffers


def pull_weights(
    group: SyncGroup,
    plan: Sequence[BucketSpec],
    version: int,
    current_version: int,
    inbox: Inbox | None = None,
) -> dict[str, torch.Tensor]:
    """Receive every bucket of sync ``version``: name -> tensor (views into the buckets,
    valid until the next sync into the same ``inbox``).

    All receives are posted at once (the transport pipelines them); headers are
    checked when everything has arrived, so a refused sync is still drained and
    the sender never hangs.
    """
    flats = (inbox or Inbox()).buffers(plan, group.device)
    heads = [torch.empty(HEADER_LEN, dtype=torch.int64, device=group.device) for _ in plan]
    works = []
    for head, flat in zip(heads, flats, strict=True):
        works += [group.broadcast_async(head), group.broadcast_async(flat)]
    for n, work in enumerate(works):
        work.wait()
        if n == 0:
            faults.reached("rollout.sync_chunk")  # the first header is in, its bytes in flight
    check_version(version, current_version)
    for index, (spec, head) in enumerate(zip(plan, heads, strict=True)):
        got = [int(v) for v in head.tolist()]
        if got != [version, index, spec.nbytes]:
            raise WeightVersionError(
                f"bucket {index} of sync {version} arrived as {got} (version, index, bytes)"
            )
    return {
        name: t for spec, flat in zip(plan, flats, strict=True) for name, t in unpack(spec, flat)
    }
