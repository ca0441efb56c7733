"""Held-out evaluation of a policy: greedy answers, then the metrics module."""

from __future__ import annotations

from collections.abc import Sequence

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from r2dist.data.schema import Sample  # noqa: E402
from r2dist.evaluation.evaluate import evaluate  # noqa: E402
from r2dist.evaluation.report import format_table, plot_bev, write_report  # noqa: E402
from r2dist.rollout.base import SamplingParams  # noqa: E402
from r2dist.tracking import keys  # noqa: E402
from r2dist.tracking.keys import flatten_eval  # noqa: E402
from r2dist.tracking.progress import stage_progress  # noqa: E402
from r2dist.train.context import RunContext  # noqa: E402


def eval_subset(samples: Sequence[Sample], size: int, seed: int) -> tuple[list[Sample], dict]:
    """The samples an evaluation scores, and how they were chosen (for metrics.json).

    ``size`` 0 (or at least the split's size): the whole split. Otherwise a random
    subset drawn with ``seed``, kept in file order: a prefix of the file would
    describe whichever scenes happen to come first (docs/method.md §5).
    """
    if size <= 0 or size >= len(samples):
        return list(samples), {"size": len(samples), "of": len(samples), "seed": None}
    picked = np.sort(np.random.default_rng(seed).choice(len(samples), size, replace=False))
    return [samples[i] for i in picked], {"size": size, "of": len(samples), "seed": seed}


def evaluate_policy(ctx: RunContext, rollout, stage: str, global_step: int, write: bool = True) -> dict:
    """Metrics of ``rollout``'s current weights on the eval split (docs/method.md §5)."""
    cfg = ctx.cfg
    samples, subset = eval_subset(ctx.eval.samples, cfg.eval.num_samples, cfg.eval.subset_seed)
    params = SamplingParams(max_new_tokens=cfg.eval.max_new_tokens, greedy=True)
    texts: list[str] = []
    size = cfg.eval.batch_size
    with stage_progress(f"eval {stage}", len(samples), 0, cfg.logging.progress) as bar:
        for start in range(0, len(samples), size):
            chunk = [s.id for s in samples[start : start + size]]
            texts.extend(group[0].text for group in rollout.generate("eval", chunk, 1, params))
            bar.update(len(chunk))
    result = evaluate(samples, texts, cfg.reward, cfg.eval.protocols)
    result.metrics["eval_subset"] = subset
    ctx.tracker.log(flatten_eval(result.metrics, prefix="eval"), global_step)
    if write:
        out = ctx.output_dir / "eval" / stage
        write_report(result, samples, out)
        (out / "responses.txt").write_text("\n\n".join(f"{s.id}: {t}" for s, t in zip(samples, texts, strict=True)))
        log_bev_plots(ctx, samples, result, global_step)
        print(f"\n[{stage}] held-out evaluation ({len(samples)} samples)\n{format_table(result.metrics)}")
    return result.metrics


def log_bev_plots(ctx: RunContext, samples, result, step: int) -> None:
    figures = []
    for i, sample in enumerate(samples[: ctx.cfg.eval.num_plots]):
        row = result.per_sample[i]
        prediction = result.trajectories[i] if row["valid"] else None
        fig, ax = plt.subplots(figsize=(4, 4))
        l2 = f"{sum(row['l2']) / len(row['l2']):.2f} m" if row["valid"] else "invalid"
        plot_bev(sample, prediction, ax, collision=row.get("collision"), title=f"{sample.id}: mean L2 {l2}")
        fig.tight_layout()
        figures.append(fig)
    ctx.tracker.log_images(keys.BEV_PLOTS, figures, step)
    for fig in figures:
        plt.close(fig)
