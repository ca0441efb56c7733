"""Summarise a dataset and draw a grid of samples: ``python tools/inspect_dataset.py DIR``.

Prints counts by scenario and quantiles of current speed and path curvature,
and writes a PNG where each sample's image sits beside a bird's-eye plot of
its history (blue), future (red) and agent boxes (grey; at 0.5 s).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections import Counter
from pathlib import Path

import numpy as np

from r2dist.data.io import Dataset, DatasetError, load_dataset
from r2dist.data.schema import Sample

QUANTILES = (0.0, 0.1, 0.5, 0.9, 1.0)
MIN_SEGMENT = 0.5  # m: shorter waypoint steps (a stopped car) carry no curvature


def path_points(s: Sample) -> np.ndarray:
    """History positions (oldest first) then the future: [len(history) + 6, 2]."""
    hist = np.array([[h.x, h.y] for h in s.history])
    return np.vstack([hist, np.asarray(s.future)])


def max_curvature(points: np.ndarray) -> float:
    """Largest |curvature| (1/m) through consecutive waypoint triples (Menger curvature)."""
    best = 0.0
    for a, b, c in zip(points[:-2], points[1:-1], points[2:], strict=True):
        ab, bc, ca = np.linalg.norm(b - a), np.linalg.norm(c - b), np.linalg.norm(a - c)
        if ab < MIN_SEGMENT or bc < MIN_SEGMENT:
            continue
        area2 = abs((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))
        best = max(best, 2.0 * area2 / (ab * bc * ca))
    return best


def _quantiles(name: str, unit: str, values: list[float]) -> str:
    q = np.quantile(np.asarray(values), QUANTILES)
    cells = "  ".join(f"p{int(p * 100)}={v:.3g}" for p, v in zip(QUANTILES, q, strict=True))
    return f"{name} ({unit}): {cells}"


def summary(ds: Dataset) -> str:
    counts = Counter(str(s.meta.get("scenario")) for s in ds)
    lines = [f"{len(ds)} samples in {ds.root}"]
    lines += [f"  {kind:22s} {n}" for kind, n in sorted(counts.items())]
    lines.append(_quantiles("current speed", "m/s", [s.speed for s in ds]))
    lines.append(
        _quantiles("max path curvature", "1/m", [max_curvature(path_points(s)) for s in ds])
    )
    lines.append(_quantiles("future end x", "m", [float(s.future[-1, 0]) for s in ds]))
    lines.append(_quantiles("future end y", "m", [float(s.future[-1, 1]) for s in ds]))
    return "\n".join(lines)


def _bev(ax, s: Sample) -> None:
    """Bird's-eye view, forward up and left to the left (plot x = -y)."""
    hist = np.array([[h.x, h.y] for h in s.history])
    fut = np.asarray(s.future)
    for x, y, length, width, yaw in s.agents[0]:
        c, si = math.cos(yaw), math.sin(yaw)
        corners = [
            (length / 2, width / 2),
            (length / 2, -width / 2),
            (-length / 2, -width / 2),
            (-length / 2, width / 2),
        ]
        pts = [(x + u * c - v * si, y + u * si + v * c) for u, v in corners]
        pts.append(pts[0])
        ax.plot([-p[1] for p in pts], [p[0] for p in pts], color="0.45", lw=0.8)
    ax.add_patch(_ego_patch())
    ax.plot(-hist[:, 1], hist[:, 0], "o-", color="tab:blue", ms=2.5, lw=1)
    ax.plot(-np.r_[0.0, fut[:, 1]], np.r_[0.0, fut[:, 0]], "o-", color="tab:red", ms=2.5, lw=1)
    reach = max(20.0, float(np.abs(np.vstack([hist, fut])).max()) + 5.0)
    ax.set_xlim(-reach / 2, reach / 2)
    ax.set_ylim(-reach * 0.25, reach * 0.75)
    ax.set_aspect("equal")
    ax.tick_params(labelsize=5)


def _ego_patch():
    from matplotlib.patches import Rectangle

    return Rectangle((-0.95, -1.05), 1.9, 4.59, color="tab:green", alpha=0.5)


def draw_grid(ds: Dataset, samples: list[Sample], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = 4
    rows = math.ceil(len(samples) / cols)
    fig, axes = plt.subplots(rows, 2 * cols, figsize=(2.4 * 2 * cols, 2.6 * rows), squeeze=False)
    for ax in axes.flat:
        ax.axis("off")
    for k, s in enumerate(samples):
        r, c = divmod(k, cols)
        ax_img, ax_bev = axes[r][2 * c], axes[r][2 * c + 1]
        ax_img.imshow(ds.load_image(s))
        cues = s.meta.get("cues") or {}
        title = f"{s.meta.get('scenario')}\nv={s.speed:.1f} cmd={cues.get('command', '-')} light={cues.get('light')}"
        ax_img.set_title(title, fontsize=6)
        ax_bev.axis("on")
        _bev(ax_bev, s)
        ax_bev.set_title(s.id, fontsize=6)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("dir", help="dataset directory (samples.jsonl + images/)")
    p.add_argument("--out", default=None, help="PNG grid to write (default: DIR/inspect.png)")
    p.add_argument("--n", type=int, default=16, help="samples in the grid (0: none)")
    p.add_argument("--scenario", default=None, help="only samples of this scenario in the grid")
    args = p.parse_args(argv)
    try:
        ds = load_dataset(args.dir)
    except DatasetError as e:
        print(f"inspect_dataset: {e}", file=sys.stderr)
        return 1
    print(summary(ds))
    chosen = [s for s in ds if args.scenario is None or s.meta.get("scenario") == args.scenario][
        : args.n
    ]
    if args.n > 0 and chosen:
        out = Path(args.out) if args.out else ds.root / "inspect.png"
        draw_grid(ds, chosen, out)
        print(f"grid of {len(chosen)} samples: {out}")
    elif args.scenario is not None and not chosen:
        print(f"inspect_dataset: no samples of scenario {args.scenario!r}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
