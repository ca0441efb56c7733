"""Evaluate planning predictions on a dataset (docs/method.md §5).

    python tools/evaluate.py --dataset DIR --predictions FILE --out OUTDIR \
        [--protocol stp3 --protocol uniad ...] [--exclude-gt-collisions] \
        [--drop-invalid-like-released] [--num-plots 6]

FILE is JSONL, one prediction a line, keyed by the dataset row's id:
    {"id": "...", "response": "<think>...</think><answer>(x1, y1), ...</answer>"}
    {"id": "...", "trajectory": [[x1, y1], ..., [x6, y6]]}
Writes OUTDIR/metrics.json, per_sample.jsonl, l2_horizon.png and
bev_worst_NN.png, and prints a table. A sample without a prediction counts
as an invalid answer (with a warning). Exit status: 0 done, 2 bad input.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from r2dist.config import RewardConfig
from r2dist.data.io import DatasetError, iter_jsonl, load_dataset
from r2dist.driving.kinematics import NUM_WAYPOINTS
from r2dist.driving.metrics import PROTOCOLS
from r2dist.evaluation import evaluate, format_table, write_report


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--dataset", required=True, help="dataset directory (samples.jsonl)")
    p.add_argument("--predictions", required=True, help="predictions JSONL")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument(
        "--protocol", action="append", choices=PROTOCOLS, help="repeatable; default: all three"
    )
    p.add_argument(
        "--exclude-gt-collisions",
        action="store_true",
        help="steps where the ground truth itself collides do not count (ST-P3 option)",
    )
    p.add_argument(
        "--drop-invalid-like-released",
        action="store_true",
        help="drop invalid answers from every figure, as the authors' released script does",
    )
    p.add_argument("--num-plots", type=int, default=6, help="bird's-eye plots of the worst samples")
    return p


def _trajectory(v: Any) -> list[list[float]] | None:
    """A [6, 2] list of numbers, or None when ``v`` is not one (non-finite values pass:
    they make an invalid prediction, not a corrupt file)."""
    ok = isinstance(v, list) and len(v) == NUM_WAYPOINTS
    ok = ok and all(isinstance(p, list) and len(p) == 2 for p in v)
    ok = ok and all(isinstance(x, (int, float)) and not isinstance(x, bool) for p in v for x in p)
    return [[float(x) for x in p] for p in v] if ok else None


def read_predictions(path: str, known_ids: set[str]) -> dict[str, Any]:
    """id -> response text or [6, 2] list; DatasetError names the file, line and field."""
    out: dict[str, Any] = {}
    lines: dict[str, int] = {}
    for line, obj in iter_jsonl(path):

        def bad(msg: str, field: str | None = None, line: int = line) -> DatasetError:
            return DatasetError(msg, path=path, line=line, field=field)

        sid = obj.get("id")
        if not isinstance(sid, str) or not sid:
            raise bad("expected a non-empty string", "id")
        if sid in lines:
            raise bad(f"duplicate id {sid!r} (first on line {lines[sid]})", "id")
        if sid not in known_ids:
            raise bad(f"id {sid!r} is not in the dataset", "id")
        if ("response" in obj) == ("trajectory" in obj):
            raise bad("expected exactly one of the fields 'response' and 'trajectory'")
        if "response" in obj:
            if not isinstance(obj["response"], str):
                raise bad("expected a string", "response")
            out[sid] = obj["response"]
        else:
            traj = _trajectory(obj["trajectory"])
            if traj is None:
                raise bad(f"expected {NUM_WAYPOINTS} [x, y] pairs of numbers", "trajectory")
            out[sid] = traj
        lines[sid] = line
    return out


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.num_plots < 0:
        print("error: --num-plots must be >= 0", file=sys.stderr)
        return 2
    try:
        dataset = load_dataset(args.dataset, check_images=False)
        samples = dataset.samples
        preds = read_predictions(args.predictions, {s.id for s in samples})
    except DatasetError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    missing = [s.id for s in samples if s.id not in preds]
    if missing:
        shown = ", ".join(missing[:5]) + (", ..." if len(missing) > 5 else "")
        print(
            f"warning: {len(missing)} of {len(samples)} samples have no prediction"
            f" and count as invalid answers: {shown}",
            file=sys.stderr,
        )
    result = evaluate(
        samples,
        [preds.get(s.id) for s in samples],
        RewardConfig(),
        protocols=tuple(dict.fromkeys(args.protocol or PROTOCOLS)),
        drop_invalid_like_released=args.drop_invalid_like_released,
        exclude_gt_collisions=args.exclude_gt_collisions,
    )
    try:
        write_report(result, samples, args.out, num_worst_plots=args.num_plots)
    except OSError as e:
        print(f"error: cannot write {args.out}: {e.strerror or e}", file=sys.stderr)
        return 2
    print(format_table(result.metrics))
    print(f"wrote {Path(args.out) / 'metrics.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
