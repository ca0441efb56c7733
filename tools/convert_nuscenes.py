"""Convert a nuScenes split into an r2dist dataset directory (no devkit needed).

    python tools/convert_nuscenes.py --dataroot /data/nuscenes --version v1.0-mini \
        --split train --out data/nusc_mini_train

See docs/nuscenes.md for the frames and what each field is derived from.
"""

from __future__ import annotations

import argparse
import sys
from typing import NoReturn

from tqdm import tqdm

from r2dist.data.io import DatasetError, load_dataset
from r2dist.data.nuscenes.convert import (
    HISTORY_POINTS,
    MIN_HISTORY,
    POSE_CHANNELS,
    ConvertStats,
    iter_samples,
    scene_keyframe_count,
    write_samples,
)
from r2dist.data.nuscenes.splits import SPLITS, VERSIONS, split_scene_names
from r2dist.data.nuscenes.tables import NuScenesError, load_tables


class _Parser(argparse.ArgumentParser):
    """Bad arguments: one line on stderr and exit 2 (no usage dump)."""

    def error(self, message: str) -> NoReturn:
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="convert_nuscenes.py", description=__doc__.split("\n")[0])
    p.add_argument("--dataroot", required=True, help="nuScenes root (holds VERSION/ and samples/)")
    p.add_argument("--version", required=True, choices=VERSIONS)
    p.add_argument("--split", required=True, choices=SPLITS, help="mini_train/mini_val for mini")
    p.add_argument("--out", required=True, help="output dataset directory")
    p.add_argument("--limit", type=int, default=None, help="stop after N samples")
    p.add_argument("--pose-channel", default="LIDAR_TOP", choices=POSE_CHANNELS)
    p.add_argument(
        "--min-history",
        type=int,
        default=MIN_HISTORY,
        choices=range(MIN_HISTORY, HISTORY_POINTS + 1),
        help="keyframes (current included) a sample needs",
    )
    return p


def _run(args: argparse.Namespace) -> ConvertStats:
    db = load_tables(args.dataroot, args.version)
    names = split_scene_names(args.version, args.split, db.scenes_by_name)
    stats = ConvertStats()
    with tqdm(total=scene_keyframe_count(db, names), unit="keyframe", file=sys.stderr) as bar:
        samples = iter_samples(
            db,
            names,
            stats,
            pose_channel=args.pose_channel,
            min_history=args.min_history,
            on_keyframe=bar.update,
        )
        stats.written = write_samples(samples, args.out, args.limit)
    return stats


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.limit is not None and args.limit < 1:
        print("convert_nuscenes.py: error: --limit must be >= 1", file=sys.stderr)
        return 2
    try:
        stats = _run(args)
        if stats.written:
            load_dataset(args.out)
    except (NuScenesError, DatasetError) as e:
        print(f"convert_nuscenes.py: error: {e}", file=sys.stderr)
        return 2
    print(
        f"{args.version} {args.split}: {stats.scenes} scenes, {stats.keyframes} keyframes; "
        f"written {stats.written}, skipped without a full 3 s future {stats.skipped_no_future}, "
        f"skipped with under {args.min_history} history keyframes {stats.skipped_short_history}"
    )
    if not stats.written:
        print("convert_nuscenes.py: error: no samples written", file=sys.stderr)
        return 1
    print(f"wrote {args.out} (checked with load_dataset)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
