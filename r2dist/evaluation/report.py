"""Evaluation report: metrics.json, per_sample.jsonl, plots and the console table.

Plots use ``matplotlib.figure.Figure`` directly (the Agg canvas, no pyplot),
so writing a report never touches a user's interactive backend and works on
headless workers. ``plot_bev`` draws into any Axes: the training loop uses
it for its wandb images.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Polygon

from r2dist.config import RewardConfig
from r2dist.data.schema import Sample
from r2dist.driving.boxes import box_corners
from r2dist.driving.metrics import HORIZONS, PROTOCOLS, ego_boxes
from r2dist.driving.vehicle import ego_box
from r2dist.evaluation.evaluate import EvalResult

_COLUMNS = [f"l2_{h}" for h, _ in HORIZONS] + ["l2_avg"]
_COL_COLUMNS = [f"collision_{h}" for h, _ in HORIZONS] + ["collision_avg"]
_BEV_EPS = RewardConfig().heading_eps  # for the drawn ego boxes' yaw, as in the metrics


def _new_figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def _box_patch(box: np.ndarray, **kw: Any) -> Polygon:
    corners = box_corners(box)
    return Polygon(corners[:, ::-1], closed=True, **kw)  # plotted as (y, x)


def plot_bev(
    sample: Sample,
    prediction: np.ndarray | None,
    ax: Axes,
    collision: Sequence[bool] | None = None,
    title: str | None = None,
    heading_eps: float = _BEV_EPS,
) -> None:
    """Bird's-eye view of one sample: history, ground truth, prediction, agents.

    Forward (x) points up and left (y) points left, as seen from above.
    Agent boxes fade from the first to the last future step; the ego box is
    drawn at each predicted waypoint, red where ``collision`` flags it.
    """
    hist = np.array([[s.x, s.y] for s in sample.history])
    gt = np.vstack([[0.0, 0.0], np.asarray(sample.future, dtype=np.float64)])
    ax.plot(hist[:, 1], hist[:, 0], "-", color="0.5", lw=1.5, label="history")
    ax.plot(gt[:, 1], gt[:, 0], "o-", color="tab:green", ms=4, lw=2, label="ground truth")
    for k, step in enumerate(sample.agents):
        alpha = 0.15 + 0.5 * (k + 1) / len(sample.agents)
        for box in step:
            ax.add_patch(_box_patch(np.asarray(box), fill=False, ec="tab:orange", alpha=alpha))
    ego = ego_box(sample.meta)
    ax.add_patch(_box_patch(np.array([0, 0, ego.length, ego.width, 0.0]), fc="0.8", ec="0.3"))
    points = [gt]
    if prediction is not None and np.isfinite(prediction).all():
        pred = np.asarray(prediction, dtype=np.float64)
        path = np.vstack([[0.0, 0.0], pred])
        ax.plot(path[:, 1], path[:, 0], "s--", color="tab:blue", ms=4, lw=1.5, label="prediction")
        flags = list(collision) if collision is not None else [False] * len(pred)
        for box, hit in zip(ego_boxes(pred[None], heading_eps, ego)[0], flags, strict=True):
            color = "tab:red" if hit else "tab:blue"
            ax.add_patch(_box_patch(box, fill=False, ec=color, lw=1.0, alpha=0.8))
        points.append(path)
    pts = np.vstack(points + [hist])
    lo, hi = pts.min(axis=0) - 8.0, pts.max(axis=0) + 8.0
    ax.set_xlim(hi[1], lo[1])  # inverted: +y (left) on the left
    ax.set_ylim(lo[0], hi[0])
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("y (m, left +)")
    ax.set_ylabel("x (m, forward)")
    ax.set_title(title or sample.id, fontsize=9)
    ax.legend(loc="lower right", fontsize=7)


def plot_l2_horizon(metrics: dict[str, Any], ax: Axes) -> None:
    """L2 at 1, 2, 3 s, one line per protocol present in ``metrics``."""
    xs = [1, 2, 3]
    for p in PROTOCOLS:
        block = metrics.get(p)
        if not block or block.get("l2_1s") is None:
            continue
        ax.plot(
            xs, [block[c] for c in _COLUMNS[:3]], "o-", label=f"{p} (avg {block['l2_avg']:.3f})"
        )
    ax.set_xticks(xs, ["1 s", "2 s", "3 s"])
    ax.set_xlabel("horizon")
    ax.set_ylabel("L2 (m)")
    ax.set_title(f"L2 vs horizon (valid {metrics['num_valid']}/{metrics['num_samples']})")
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)


def _cell(v: float | None, digits: int = 3) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def format_table(metrics: dict[str, Any]) -> str:
    """The console summary: one row per protocol, then validity, rewards, feasibility."""
    labels = _COLUMNS + [c.replace("collision_", "col%_") for c in _COL_COLUMNS]
    head = f"{'protocol':<13}" + "".join(f"{c:>10}" for c in labels)
    lines = [head, "-" * len(head)]
    for p in PROTOCOLS:
        block = metrics.get(p)
        if block is None:
            continue
        cells = [_cell(block.get(c)) for c in _COLUMNS] + [
            _cell(block.get(c), 2) if c in block else "" for c in _COL_COLUMNS
        ]
        lines.append(f"{p:<13}" + "".join(f"{c:>10}" for c in cells))
    lines.append(
        f"valid {metrics['valid_rate']:.3f} ({metrics['num_valid']}/{metrics['num_samples']})"
    )
    rw = metrics["reward"]
    lines.append("reward  " + "  ".join(f"{k} {_cell(v, 4)}" for k, v in rw.items()))
    feas = metrics["feasibility"]
    lines.append("feasibility violations  " + "  ".join(f"{k} {_cell(v)}" for k, v in feas.items()))
    opts = metrics.get("options", {})
    if opts.get("exclude_gt_collisions") or opts.get("gt_collision_steps"):
        lines.append(
            f"ground-truth collision steps {opts['gt_collision_steps']}"
            f" ({'excluded' if opts['exclude_gt_collisions'] else 'not excluded'})"
        )
    if opts.get("drop_invalid_like_released"):
        lines.append(f"released-script mode: {opts['num_dropped']} invalid answers dropped")
    return "\n".join(lines)


def worst_rows(result: EvalResult, count: int) -> list[int]:
    """Indices of the valid samples with the largest mean L2, worst first."""
    scored = [(float(np.mean(r["l2"])), i) for i, r in enumerate(result.per_sample) if r["valid"]]
    return [i for _, i in sorted(scored, key=lambda t: (-t[0], t[1]))[:count]]


def write_report(
    result: EvalResult, samples: Sequence[Sample], out_dir: str | Path, num_worst_plots: int = 6
) -> list[Path]:
    """Write metrics.json, per_sample.jsonl, l2_horizon.png and bev_worst_NN.png; returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "metrics.json", out / "per_sample.jsonl", out / "l2_horizon.png"]
    paths[0].write_text(json.dumps(result.metrics, indent=2, allow_nan=False) + "\n")
    with paths[1].open("w", encoding="utf-8") as fh:
        for row in result.per_sample:
            fh.write(json.dumps(row, ensure_ascii=False, allow_nan=False) + "\n")
    fig = _new_figure(5, 3.5)
    plot_l2_horizon(result.metrics, fig.add_subplot())
    fig.tight_layout()
    fig.savefig(paths[2])
    for rank, i in enumerate(worst_rows(result, num_worst_plots), start=1):
        row = result.per_sample[i]
        fig = _new_figure(5, 6)
        title = f"#{rank} {row['id']}  mean L2 {np.mean(row['l2']):.2f} m"
        plot_bev(samples[i], result.trajectories[i], fig.add_subplot(), row["collision"], title)
        fig.tight_layout()
        path = out / f"bev_worst_{rank:02d}.png"
        fig.savefig(path)
        paths.append(path)
    return paths
