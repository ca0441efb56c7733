"""Weight-sync throughput: bucketed broadcast vs one call per tensor vs one raw buffer.

    python tools/bench_sync.py                       # 10 MB, 100 MB, 1 GB; 2 processes
    python tools/bench_sync.py --sizes-mb 10 100 --procs 3 --bucket-mb 32

Processes 0..P-1 form the same gloo group the Ray runtime uses
(``r2dist.sync.broadcast.SyncGroup``) on 127.0.0.1. Process 0 holds
plain fp32 tensors shaped like a transformer's (24 layers of q/k/v with
biases, o, gate/up/down, two norms; embeddings and an LM head), sized to each
model size. Per size, in the same run:

- ``bucketed``: ``push_weights`` -> ``pull_weights``, the production path
  (pack into ``ray.sync_bucket_mb`` buckets with version headers, unpack as views);
- ``per_tensor``: one broadcast per tensor;
- ``raw``: one broadcast of a single preallocated flat buffer of the same bytes
  (the transport's ceiling: no packing, no headers).

Each figure is the median over ``--reps`` of the slowest process's time.
Prints a table, then one JSON line, also written to ``docs/results/bench_sync.json``
(``--result``; ``r2dist.results``: the command, commit, date and machine beside it).
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import socket
import statistics
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import torch

from r2dist import results

LAYERS = 24
METHODS = ("bucketed", "per_tensor", "raw")


def transformer_shapes(size_mb: float, itemsize: int = 4) -> list[tuple[str, tuple[int, ...]]]:
    """Tensor shapes of a 24-layer transformer of about ``size_mb`` MB (hidden h, MLP 4h, vocab 16h)."""
    h = max(16, round(math.sqrt(size_mb * 1e6 / itemsize / (LAYERS * 16 + 32)) / 16) * 16)
    shapes = [("embed", (16 * h, h))]
    for i in range(LAYERS):
        for name in ("q", "k", "v"):
            shapes += [(f"l{i}.{name}.weight", (h, h)), (f"l{i}.{name}.bias", (h,))]
        shapes += [(f"l{i}.o.weight", (h, h)), (f"l{i}.up.weight", (4 * h, h))]
        shapes += [(f"l{i}.gate.weight", (4 * h, h)), (f"l{i}.down.weight", (h, 4 * h))]
        shapes += [(f"l{i}.norm1.weight", (h,)), (f"l{i}.norm2.weight", (h,))]
    return shapes + [("norm.weight", (h,)), ("lm_head.weight", (16 * h, h))]


class _Params(torch.nn.Module):
    def __init__(self, shapes: Sequence[tuple[str, tuple[int, ...]]]):
        super().__init__()
        for name, shape in shapes:
            self.register_parameter(name, torch.nn.Parameter(torch.randn(shape)))


def _timed(fn, barrier) -> float:
    barrier()
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def _measure(
    rank: int, group, size: float, bucket_mb: float, reps: int, first_version: int
) -> tuple:
    """(bytes, tensors, buckets, {method: [seconds per rep]}) of one model size."""
    from r2dist.sync.broadcast import Inbox, Staging, pull_weights, push_weights
    from r2dist.sync.buckets import plan_buckets

    flag = torch.zeros(1)

    def barrier() -> None:
        group.broadcast(flag)

    shapes = [(name.replace(".", "_"), shape) for name, shape in transformer_shapes(size)]
    plan = plan_buckets([(n, s, torch.float32) for n, s in shapes], int(bucket_mb * 2**20))
    nbytes = sum(spec.nbytes for spec in plan)
    raw = torch.empty(nbytes, dtype=torch.uint8)
    model = _Params(shapes) if rank == 0 else None
    tensors = [p.data for p in model.parameters()] if model else [torch.empty(s) for _, s in shapes]

    staging, inbox = Staging(), Inbox()  # kept from sync to sync, as the actors keep them

    def bucketed(version: int) -> None:
        if model is not None:
            push_weights(model, plan, version, group, staging)
        else:
            pull_weights(group, plan, version, version - 1, inbox)

    times: dict[str, list[float]] = {m: [] for m in METHODS}
    for rep in range(reps):
        times["bucketed"].append(_timed(lambda v=first_version + rep: bucketed(v), barrier))
        times["per_tensor"].append(_timed(lambda: [group.broadcast(t) for t in tensors], barrier))
        times["raw"].append(_timed(lambda: group.broadcast(raw), barrier))
    return nbytes, len(shapes), len(plan), times


def _member(
    rank: int, procs: int, port: int, sizes: list[float], bucket_mb: float, reps: int, out
) -> None:
    from r2dist.sync.broadcast import SyncGroup

    torch.set_num_threads(1)
    group = SyncGroup("127.0.0.1", port, rank, procs, "gloo", 600.0, local_ip="127.0.0.1")
    for index, size in enumerate(sizes):
        out.put((rank, size, *_measure(rank, group, size, bucket_mb, reps, 1 + index * reps)))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run(sizes: list[float], procs: int, bucket_mb: float, reps: int) -> list[dict]:
    ctx = mp.get_context("spawn")
    out = ctx.Queue()
    port = _free_port()
    members = [
        ctx.Process(target=_member, args=(r, procs, port, sizes, bucket_mb, reps, out))
        for r in range(procs)
    ]
    for p in members:
        p.start()
    by_size: dict[float, list] = {}
    for _ in range(procs * len(sizes)):
        rank, size, nbytes, n_tensors, n_buckets, times = out.get(timeout=3600)
        by_size.setdefault(size, []).append((nbytes, n_tensors, n_buckets, times))
    for p in members:
        p.join(timeout=60)
    rows = []
    for size in sizes:
        entries = by_size[size]
        nbytes, n_tensors, n_buckets, _ = entries[0]
        row = {"size_mb": size, "bytes": nbytes, "tensors": n_tensors, "buckets": n_buckets}
        for m in METHODS:
            slowest = [max(e[3][m][i] for e in entries) for i in range(reps)]
            row[f"{m}_s"] = statistics.median(slowest)
            row[f"{m}_gb_s"] = nbytes / row[f"{m}_s"] / 1e9
        for m in ("bucketed", "per_tensor"):
            row[f"{m}_vs_raw"] = row["raw_s"] / row[f"{m}_s"]
        rows.append(row)
    return rows


def table(rows: list[dict]) -> str:
    head = f"{'size':>8} {'tensors':>7} {'buckets':>7} {'bucketed GB/s':>14} {'per-tensor GB/s':>16} {'raw GB/s':>9} {'bucketed/raw':>13} {'per-tensor/raw':>15}"
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(
            f"{r['size_mb']:>6g}MB {r['tensors']:>7} {r['buckets']:>7} {r['bucketed_gb_s']:>14.3f} "
            f"{r['per_tensor_gb_s']:>16.3f} {r['raw_gb_s']:>9.3f} {r['bucketed_vs_raw']:>13.2f} "
            f"{r['per_tensor_vs_raw']:>15.2f}"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes-mb", type=float, nargs="+", default=[10, 100, 1000])
    parser.add_argument("--procs", type=int, default=2, help="group size: 1 sender + receivers")
    parser.add_argument("--bucket-mb", type=float, default=64.0, help="as ray.sync_bucket_mb")
    parser.add_argument("--reps", type=int, default=3)
    parser.add_argument("--result", type=Path, default=results.default_path("bench_sync"),
                        help="the result file to write (r2dist.results)")
    args = parser.parse_args(argv)
    bad = [
        (name, value)
        for name, value, ok in (
            ("--procs", args.procs, args.procs >= 2),
            ("--reps", args.reps, args.reps >= 1),
            ("--bucket-mb", args.bucket_mb, args.bucket_mb > 0),
            ("--sizes-mb", args.sizes_mb, all(s > 0 for s in args.sizes_mb)),
        )
        if not ok
    ]
    if bad:
        print(
            f"error: {bad[0][0]}={bad[0][1]} is out of range (procs >= 2, reps >= 1, sizes > 0)",
            file=sys.stderr,
        )
        return 2
    rows = run(args.sizes_mb, args.procs, args.bucket_mb, args.reps)
    print(
        f"gloo broadcast on 127.0.0.1, {args.procs} processes, buckets of {args.bucket_mb:g} MB, "
        f"median of {args.reps}, fp32 ({torch.get_num_threads()} torch threads here)"
    )
    print(table(rows))
    figures = {"bench": "sync", "procs": args.procs, "bucket_mb": args.bucket_mb, "rows": rows}
    print(json.dumps(figures))
    results.write(args.result, figures)
    return 0


if __name__ == "__main__":
    sys.exit(main())
