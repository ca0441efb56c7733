"""The GPU backends: vLLM 0.34's own trainer-side weight-transfer engines.

Imported only when a run uses ``rollout.engine=vllm`` (a CPU install has no
vLLM). ``nccl`` broadcasts from learner rank 0 to every engine's GPU workers;
``ipc`` is for a learner rank sharing its GPU with an engine: under ZeRO-3
every rank gathers each bucket, so every rank holds every parameter, vLLM
all-gathers the ranks' IPC handles over DeepSpeed's process group, and each
engine maps the copy on its own GPU (matched by GPU UUID). Both run packed
(bounded buffers), so a gathered bucket is copied out before the next is
gathered. What r2dist relied on is listed in docs/gpu.md and checked against
the real package by tools/check_vllm_api.py.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from functools import cached_property

import torch
from vllm.distributed.weight_transfer import (
    ParamMeta,
    WeightSource,
    WeightTransferTrainerFactory,
)
from vllm.distributed.weight_transfer.ipc_engine import IPCTrainerInitInfo
from vllm.distributed.weight_transfer.nccl_engine import NCCLTrainerInitInfo

from r2dist.sync.broadcast import free_endpoint, release_endpoint
from r2dist.sync.buckets import largest_bucket_bytes
from r2dist.sync.client import RolloutClient
from r2dist.sync.senders import SenderSpec
from r2dist.sync.source import ModelWeights

log = logging.getLogger(__name__)


class Zero3Source(WeightSource):
    """vLLM's ``WeightSource`` over r2dist's ``ModelWeights``: every rank owns every
    parameter (``owners=None``), and ``iter_full`` gathers one bucket at a time."""

    def __init__(self, weights: ModelWeights):
        self.weights = weights

    @cached_property
    def metadata(self) -> list[ParamMeta]:
        return [ParamMeta(name, dtype, shape) for name, shape, dtype in self.weights.metadata]

    def iter_full(self) -> Iterator[tuple[str, torch.Tensor]]:
        return self.weights.iter_full()


def trainer_init_info(spec: SenderSpec, source: ModelWeights):
    """The backend's ``TrainerInitInfo`` (rank 0 opens the NCCL endpoint), with a packed
    buffer that holds the largest bucket: ``ray.sync_bucket_mb`` alone (64 MiB) is
    smaller than a 7B model's embedding (1,039.5 MiB), which vLLM's producer refuses."""
    bucket_bytes = largest_bucket_bytes(source.plan)
    if spec.rank == 0:
        log.info(
            "weight sync: vLLM packed buffer %.1f MiB (the largest bucket; ray.sync_bucket_mb=%s)",
            bucket_bytes / 2**20, spec.bucket_mb,
        )
    if spec.backend == "ipc":
        return IPCTrainerInitInfo(rank=spec.rank, packed=True, packed_buffer_size_bytes=bucket_bytes)
    host, port = ("", 0)
    if spec.rank == 0:
        host, port = free_endpoint()
        release_endpoint(port)  # vLLM's own rendezvous store binds it
    return NCCLTrainerInitInfo(
        master_address=host,
        master_port=port,
        world_size=1 + spec.num_engines * spec.ranks_per_engine,
        rank=spec.rank,
        packed=True,
        packed_buffer_size_bytes=bucket_bytes,
    )


class VLLMSender:
    """A vLLM trainer engine with r2dist's client (which stamps the version)."""

    def __init__(self, spec: SenderSpec, client: RolloutClient, source: ModelWeights):
        self.client = client
        self.engine = WeightTransferTrainerFactory.trainer_init(
            trainer_init_info(spec, source), client=client, source=Zero3Source(source)
        )

    def send_weights(self) -> None:
        self.engine.send_weights()

    def shutdown(self) -> None:
        self.engine.shutdown()

