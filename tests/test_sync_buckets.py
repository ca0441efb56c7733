"""Weight-sync buckets: layout, packing bit for bit, versions, the gloo broadcast (CPU)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from r2dist.sync.buckets import (
    BucketSpec,
    WeightVersionError,
    check_version,
    pack,
    plan_buckets,
    plan_for,
    unpack,
)

# --- bucket layout ---------------------------------------------------------------------------


def test_bucket_layout_by_hand() -> None:
    spec = BucketSpec(("a", "b", "c"), ((3,), (5,), ()), ("float32", "bfloat16", "int64"))
    # a: 12 bytes at 0; b: 10 bytes at 16; c: 8 bytes at 32 (16-byte aligned starts)
    assert spec.offsets == [0, 16, 32] and spec.nbytes == 40
    assert BucketSpec.from_plain(spec.as_plain()) == spec


def test_plan_respects_the_budget_and_isolates_big_tensors() -> None:
    meta = [
        ("a", (4,), "float32"),
        ("b", (4,), "float32"),
        ("big", (100,), "float32"),
        ("c", (2,), "float32"),
    ]
    plan = plan_buckets(meta, bucket_bytes=40)
    assert [s.names for s in plan] == [("a", "b"), ("big",), ("c",)]
    assert [s.nbytes for s in plan] == [32, 400, 8]


DTYPES = [torch.float32, torch.bfloat16, torch.float16, torch.int64, torch.uint8]


@st.composite
def named_tensors(draw):
    n = draw(st.integers(1, 8))
    out = []
    for i in range(n):
        shape = tuple(draw(st.lists(st.integers(0, 5), max_size=3)))
        dtype = draw(st.sampled_from(DTYPES))
        gen = torch.Generator().manual_seed(draw(st.integers(0, 2**31)))
        t = (torch.rand(shape, generator=gen) * 200 - 100).to(dtype)
        out.append((f"layer{i}.weight", t))
    return out


@settings(max_examples=60, deadline=None)
@given(named_tensors(), st.integers(1, 400))
def test_pack_unpack_round_trips_bit_for_bit(named, budget) -> None:
    plan = plan_for(named, budget)
    assert [n for s in plan for n in s.names] == [n for n, _ in named]
    assert all(s.nbytes <= budget or len(s.names) == 1 for s in plan)
    tensors = dict(named)
    for spec in plan:
        flat = pack(spec, [tensors[n] for n in spec.names])
        assert flat.dtype == torch.uint8 and flat.numel() == spec.nbytes
        for name, got in unpack(spec, flat):
            want = tensors[name]
            assert got.dtype == want.dtype and got.shape == want.shape
            assert torch.equal(
                got.reshape(-1).view(torch.uint8), want.reshape(-1).view(torch.uint8)
            )


def test_pack_names_the_tensor_that_disagrees_with_the_plan() -> None:
    spec = BucketSpec(("w",), ((2, 2),), ("bfloat16",))
    with pytest.raises(ValueError, match="'w' is float32"):
        pack(spec, [torch.zeros(2, 2)])


def test_a_sync_must_be_newer_than_the_loaded_weights() -> None:
    check_version(3, 2)
    for stale in (2, 1):
        with pytest.raises(WeightVersionError, match=f"version {stale}: version 2"):
            check_version(stale, 2)


GLOO_PEER = """
import json, os, sys
import torch
from r2dist.sync.broadcast import SyncGroup, pull_weights, push_weights
from r2dist.sync.buckets import WeightVersionError
from r2dist.sync.source import sync_plan

rank, port = int(sys.argv[1]), int(sys.argv[2])
group = SyncGroup("127.0.0.1", port, rank, 2, "gloo", 60.0, local_ip="127.0.0.1")

class Weights(torch.nn.Module):
    def __init__(self, scale):
        super().__init__()
        self.embed = torch.nn.Parameter(torch.arange(12.0).reshape(3, 4) * scale)
        self.norm = torch.nn.Parameter(torch.full((5,), scale, dtype=torch.bfloat16))

plan = sync_plan(Weights(1.0), 32 / 2**20)  # 32-byte buckets: one tensor each
syncs = [(1, 1.0), (1, 9.0), (2, 2.0)]  # the second is stale
if rank == 0:
    for version, scale in syncs:
        push_weights(Weights(scale), plan, version, group)
else:
    held, loaded, outcomes = {}, 0, []
    for version, _ in syncs:
        try:
            got = pull_weights(group, plan, version, loaded)
            held.update((n, t.clone()) for n, t in got.items())
            loaded, outcome = version, "ok"
        except WeightVersionError as exc:
            outcome = str(exc)
        outcomes.append(outcome)
    print(json.dumps({"outcomes": outcomes, "held": {k: v.float().tolist() for k, v in held.items()}}))
sys.stdout.flush()
os._exit(0)  # gloo's group destructor aborts at interpreter exit when its peer has gone
"""


def test_broadcast_refuses_a_stale_sync_drains_it_and_stays_in_step() -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    peers = [
        subprocess.Popen(
            [sys.executable, "-c", GLOO_PEER, str(r), str(port)], stdout=subprocess.PIPE, text=True
        )
        for r in (0, 1)
    ]
    outs = [p.communicate(timeout=120)[0] for p in peers]
    assert [p.returncode for p in peers] == [0, 0]
    got = json.loads(outs[1])
    assert got["outcomes"] == ["ok", "refused weights of version 1: version 1 is loaded", "ok"]
    assert got["held"]["norm"] == [2.0] * 5  # version 2's weights, never the refused sync's 9.0
    assert got["held"]["embed"] == (torch.arange(12.0).reshape(3, 4) * 2).tolist()
