"""The bucket layout of a weight sync, shared by every transport.

A sync moves the learner's tensors in buckets: each bucket is one flat uint8
buffer holding several tensors back to back (each start aligned to ``ALIGN``
bytes), described by names, shapes and dtypes alone. A receiver that holds the
plan (the list of ``BucketSpec``) can allocate every buffer and unpack it with
no other message, so the same code serves gloo on CPU (Ray) and NCCL into vLLM:
only the transport differs.

On the ``broadcast`` transport each bucket is preceded by an int64 header
(version, index, nbytes). A receiver refuses a sync whose version is not newer
than the weights it holds, or whose headers disagree with its plan: it loads
nothing, still receives every bucket so the sender never hangs, and raises
(``sync.broadcast.pull_weights``).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import torch

ALIGN = 16  # bytes: any dtype's view of an aligned uint8 slice is valid
HEADER_LEN = 3  # version, bucket index, payload bytes



class WeightVersionError(RuntimeError):
    """A sync refused: stale version, or buckets that do not match the plan."""


def dtype_name(dtype: torch.dtype) -> str:
    return str(dtype).removeprefix("torch.")


def dtype_from_name(name: str) -> torch.dtype:
    dtype = getattr(torch, name, None)
    if not isinstance(dtype, torch.dtype):
        raise ValueError(f"'{name}' is not a torch dtype")
    return dtype


def _nbytes(shape: Sequence[int], dtype: str) -> int:
    n = 1
    for d in shape:
        n *= int(d)
    return n * dtype_from_name(dtype).itemsize


def _aligned(n: int) -> int:
    return -(-n // ALIGN) * ALIGN


@dataclass(frozen=True)
class BucketSpec:
    """Which tensors one bucket holds, in order; dtypes by name ("bfloat16")."""

    names: tuple[str, ...]
    shapes: tuple[tuple[int, ...], ...]
    dtypes: tuple[str, ...]

    def __post_init__(self) -> None:
        if not len(self.names) == len(self.shapes) == len(self.dtypes):
            raise ValueError("a bucket needs one shape and one dtype per name")

    @classmethod
    def from_plain(cls, plain: Sequence[Sequence]) -> BucketSpec:
        """From ``as_plain()`` (lists of str/int), as sent through RPCs."""
        names, shapes, dtypes = plain
        return cls(tuple(names), tuple(tuple(int(d) for d in s) for s in shapes), tuple(dtypes))

    def as_plain(self) -> tuple[list[str], list[list[int]], list[str]]:
        return list(self.names), [list(s) for s in self.shapes], list(self.dtypes)

    @property
    def offsets(self) -> list[int]:
        """Byte offset of each tensor in the flat buffer."""
        out, pos = [], 0
        for shape, dtype in zip(self.shapes, self.dtypes, strict=True):
            out.append(pos)
            pos = _aligned(pos + _nbytes(shape, dtype))
        return out

    @property
    def nbytes(self) -> int:
        if not self.names:
            return 0
        return self.offsets[-1] + _nbytes(self.shapes[-1], self.dtypes[-1])


def plan_buckets(
    meta: Iterable[tuple[str, Sequence[int], torch.dtype | str]], bucket_bytes: int
) -> list[BucketSpec]:
    """Greedy buckets of at most ``bucket_bytes`` (a bigger tensor gets a bucket of its own)."""
    if bucket_bytes <= 0:
        raise ValueError(f"bucket_bytes must be positive, got {bucket_bytes}")
    plans: list[BucketSpec] = []
    names: list[str] = []
    shapes: list[tuple[int, ...]] = []
    dtypes: list[str] = []
    for name, shape, dtype in meta:
        dt = dtype if isinstance(dtype, str) else dtype_name(dtype)
        trial = BucketSpec((*names, name), (*shapes, tuple(shape)), (*dtypes, dt))
        if names and trial.nbytes > bucket_bytes:
            plans.append(BucketSpec(tuple(names), tuple(shapes), tuple(dtypes)))
            names, shapes, dtypes = [], [], []
        names.append(name)
        shapes.append(tuple(int(d) for d in shape))
        dtypes.append(dt)
    if names:
        plans.append(BucketSpec(tuple(names), tuple(shapes), tuple(dtypes)))
    return plans


def largest_bucket_bytes(plan: Sequence[BucketSpec]) -> int:
    """The buffer every bucket of ``plan`` fits in: a tensor larger than the bucket size
    has a bucket of its own, so this is at least the largest tensor (vLLM's packed
    producer raises for a tensor larger than its buffer)."""
    return max((spec.nbytes for spec in plan), default=1)


def plan_for(named: Iterable[tuple[str, torch.Tensor]], bucket_bytes: int) -> list[BucketSpec]:
    return plan_buckets(((n, t.shape, t.dtype) for n, t in named), bucket_bytes)


def pack(
    spec: BucketSpec, tensors: Sequence[torch.Tensor], device: torch.device | None = None
) -> torch.Tensor:
    """The bucket's flat uint8 buffer (on ``device``, default the first tensor's)."""
    if len(tensors) != len(spec.names):
        raise ValueError(f"bucket of {len(spec.names)} tensors given {len(tensors)}")
    device = device if device is not None else (tensors[0].device if tensors else None)
    flat = torch.zeros(spec.nbytes, dtype=torch.uint8, device=device)
    for name, shape, dtype, offset, t in zip(
        spec.names, spec.shapes, spec.dtypes, spec.offsets, tensors, strict=True
    ):
        if tuple(t.shape) != shape or dtype_name(t.dtype) != dtype:
            raise ValueError(
                f"tensor '{name}' is {dtype_name(t.dtype)}{list(t.shape)}, the plan says {dtype}{list(shape)}"
            )
        raw = t.detach().contiguous().reshape(-1).view(torch.uint8)
        flat[offset : offset + raw.numel()].copy_(raw)
    return flat


def unpack(spec: BucketSpec, flat: torch.Tensor) -> list[tuple[str, torch.Tensor]]:
    """(name, tensor) views into ``flat``: no copy."""
    if flat.dtype != torch.uint8 or flat.numel() != spec.nbytes:
        raise ValueError(
            f"bucket buffer must be {spec.nbytes} uint8, got {flat.numel()} {flat.dtype}"
        )
    out = []
    for name, shape, dtype, offset in zip(
        spec.names, spec.shapes, spec.dtypes, spec.offsets, strict=True
    ):
        n = _nbytes(shape, dtype)
        out.append((name, flat[offset : offset + n].view(dtype_from_name(dtype)).view(shape)))
    return out


def header(
    version: int, index: int, nbytes: int, device: torch.device | None = None
) -> torch.Tensor:
    return torch.tensor([version, index, nbytes], dtype=torch.int64, device=device)


def _stale(version: int, current: int) -> str:
    return f"refused weights of version {version}: version {current} is loaded"


def check_version(version: int, current: int) -> None:
    """A sync must bring weights newer than those held."""
    if version <= current:
        raise WeightVersionError(_stale(version, current))
