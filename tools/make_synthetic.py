"""Write a synthetic driving dataset: ``python tools/make_synthetic.py --out DIR --n N --seed S``."""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from pathlib import Path

from r2dist import results
from r2dist.data.io import DatasetError, load_dataset
from r2dist.data.synthetic import generate_dataset


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument(
        "--out", required=True, help="dataset directory to write (samples.jsonl + images/)"
    )
    p.add_argument("--n", type=int, required=True, help="number of samples")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--image-size", type=int, default=112, help="square image side in pixels")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--result", type=Path, default=None,
                   help="also write the throughput as a result file (r2dist.results), "
                   "e.g. docs/results/synthetic_throughput.json")
    args = p.parse_args(argv)
    if args.n < 1:
        p.error("--n must be >= 1")
    if args.image_size < 16:
        p.error("--image-size must be >= 16")
    start = time.perf_counter()
    try:
        out = generate_dataset(
            args.out, args.n, args.seed, args.image_size, progress=not args.no_progress
        )
        ds = load_dataset(out)
    except (OSError, DatasetError) as e:
        print(f"make_synthetic: {e}", file=sys.stderr)
        return 1
    elapsed = time.perf_counter() - start
    counts = Counter(s.meta["scenario"] for s in ds)
    print(
        f"wrote {len(ds)} samples to {out} in {elapsed:.1f} s ({len(ds) / elapsed:.1f} samples/s)"
    )
    for kind, n in sorted(counts.items()):
        print(f"  {kind:22s} {n}")
    if args.result is not None:
        figures = {"samples": len(ds), "image_size": args.image_size, "seconds": round(elapsed, 2),
                   "samples_per_s": round(len(ds) / elapsed, 1), "scenarios": dict(sorted(counts.items()))}
        results.write(args.result, figures)
    return 0


if __name__ == "__main__":
    sys.exit(main())
