"""Planning evaluation (docs/method.md §5): metrics over a dataset and the report files."""

from r2dist.evaluation.evaluate import EvalResult, evaluate
from r2dist.evaluation.report import format_table, plot_bev, write_report

__all__ = ["EvalResult", "evaluate", "format_table", "plot_bev", "write_report"]
