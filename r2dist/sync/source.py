"""The learner's weights as a transfer source: metadata, and one gathered pass.

Under ZeRO-3 no rank holds a whole parameter, so a pass gathers one bucket's
parameters at a time (a collective: every learner rank iterates, in the same
order) and memory never holds more than one gathered bucket. Only parameters
travel: buffers are not trained, and the engine loaded the same ones from the
same checkpoint. vLLM's ``WeightSource`` is an adapter over this class
(``sync.vllm_senders``).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from functools import cached_property

import torch

from r2dist.sync.buckets import BucketSpec, plan_buckets


def named_weights(model: torch.nn.Module) -> list[tuple[str, torch.nn.Parameter]]:
    """Every parameter under every name it has: tied embeddings travel as both
    ``embed_tokens`` and ``lm_head``. vLLM's layerwise reload rebuilds each layer from
    the names it receives and puts a layer that received none back as it was, so a
    tied ``lm_head`` left out would keep the old weights (Qwen2.5-VL-3B ties them)."""
    return list(model.named_parameters(remove_duplicate=False))


def parameter_meta(model: torch.nn.Module) -> list[tuple[str, tuple[int, ...], torch.dtype]]:
    """(name, full shape, dtype) of every parameter; ZeRO-3 keeps the full shape in ``ds_shape``."""
    return [(name, tuple(getattr(p, "ds_shape", p.shape)), p.dtype) for name, p in named_weights(model)]


def sync_plan(model: torch.nn.Module, bucket_mb: float) -> list[BucketSpec]:
    return plan_buckets(parameter_meta(model), int(bucket_mb * 2**20))


def gathered(tensors: list[torch.Tensor]):
    """Gather ZeRO-3 partitions of ``tensors`` for the block (all learner ranks at once)."""
    partitioned = list({id(t): t for t in tensors if hasattr(t, "ds_id")}.values())  # tied: once
    if not partitioned:
        return contextlib.nullcontext()
    import deepspeed

    return deepspeed.zero.GatheredParameters(partitioned, modifier_rank=None)


class ModelWeights:
    """``model``'s parameters in buckets of about ``bucket_mb`` MiB."""

    def __init__(self, model: torch.nn.Module, bucket_mb: float):
        self.model = model
        self.bucket_mb = bucket_mb

    @cached_property
    def metadata(self) -> list[tuple[str, tuple[int, ...], torch.dtype]]:
        return parameter_meta(self.model)

    @cached_property
    def plan(self) -> list[BucketSpec]:
        return sync_plan(self.model, self.bucket_mb)

    def iter_buckets(self) -> Iterator[tuple[BucketSpec, list[torch.Tensor]]]:
        """Each bucket's full tensors, valid until the next item (they are gathered)."""
        params = dict(named_weights(self.model))
        for spec in self.plan:
            tensors = [params[name] for name in spec.names]
            with gathered(tensors):
                yield spec, [t.data for t in tensors]

    def iter_full(self) -> Iterator[tuple[str, torch.Tensor]]:
        for spec, tensors in self.iter_buckets():
            yield from zip(spec.names, tensors, strict=True)
