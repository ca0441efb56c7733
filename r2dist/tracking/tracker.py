"""Where a run's numbers go: ``metrics.jsonl`` always, wandb when enabled.

Every record is also kept on disk (scalars in ``metrics.jsonl``, figures under
``media/``, tables under ``tables/``), so a run with wandb off loses nothing.
wandb is imported only when ``logging.wandb`` is on and its mode is not
``disabled``. The tracker is a leaf: it gets the logging settings and the run's
config as plain values, and never loads or validates a recipe.

``metrics.jsonl`` holds one line per step: it is repaired when opened (a line
torn by a kill is dropped, and so are the steps after ``keep_through``, which a
resumed run logs again), and a second ``log`` at a step merges into its line.

wandb gets our ``step`` as a logged value and as the x axis of every chart
(``define_metric``), never as its internal step: that one must grow strictly,
so a step counter that restarts with each stage, or a resume from a checkpoint
older than the last logged step, would otherwise have its points dropped.
"""

from __future__ import annotations

import json
import math
import numbers
import os
import re
import secrets
import string
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

from r2dist.config import LoggingConfig
from r2dist.durable import write_atomic

METRICS_FILE = "metrics.jsonl"
RUN_ID_FILE = "wandb_run_id"
_ID_CHARS = string.ascii_lowercase + string.digits


def _scalar(key: str, value: Any) -> int | float:
    """A metric value as a JSON number (numpy and 0-d torch values included)."""
    if isinstance(value, numbers.Integral):
        return int(value)
    try:
        return float(value)
    except (TypeError, ValueError):
        raise TypeError(f"metric '{key}' is not a number: {value!r}") from None


def _json_number(value: int | float) -> int | float | None:
    """Strict JSON has no NaN or infinity: those are written as null."""
    return value if isinstance(value, int) or math.isfinite(value) else None


def _slug(key: str) -> str:
    """A metric key as one safe file or directory name: ``eval/bev`` -> ``eval_bev``."""
    return re.sub(r"[^\w.-]+", "_", key).strip("._") or "media"


class MetricsFile:
    """``metrics.jsonl``: one JSON object per step, appended as steps are logged."""

    def __init__(self, path: Path, keep_through: int | None = None) -> None:
        self.path = path
        records, whole = _records(path)
        kept = [r for r in records if keep_through is None or r["step"] <= keep_through]
        if len(kept) != len(records) or not whole:
            self._rewrite(kept)
        self._steps = {r["step"] for r in kept}
        self._fh = path.open("a", encoding="utf-8")

    def write(self, record: dict[str, Any]) -> None:
        """Append ``record``'s line, or merge it into the line of its step."""
        step = record["step"]
        if step in self._steps:
            records, _ = _records(self.path)
            merged = [{**r, **record} if r["step"] == step else r for r in records]
            self._fh.close()
            self._rewrite(merged)
            self._fh = self.path.open("a", encoding="utf-8")
            return
        self._fh.write(json.dumps(record, allow_nan=False) + "\n")
        self._fh.flush()
        self._steps.add(step)

    def _rewrite(self, records: list[dict[str, Any]]) -> None:
        write_atomic(self.path, "".join(json.dumps(r, allow_nan=False) + "\n" for r in records))

    @property
    def closed(self) -> bool:
        return self._fh.closed

    def close(self) -> None:
        self._fh.close()


def _records(path: Path) -> tuple[list[dict[str, Any]], bool]:
    """(the step records of ``path``, whether every line was one): a line torn by a
    kill, or any other line that is not a whole step record, is left out."""
    if not path.exists():
        return [], True
    lines = path.read_text(encoding="utf-8", errors="replace").splitlines(keepends=True)
    records = []
    for line in lines:
        try:
            record = json.loads(line) if line.endswith("\n") else None
        except json.JSONDecodeError:
            continue
        if isinstance(record, dict) and isinstance(record.get("step"), int):
            records.append(record)
    return records, len(records) == len(lines)


class Tracker:
    """Log scalars, images and tables of one run (a context manager; ``finish`` closes it).

    ``run_config``: the resolved config as plain values, shown in wandb's run config.
    ``keep_through``: the step a resumed run continues after; later records in
    ``metrics.jsonl`` are from lost work and are dropped.
    """

    def __init__(
        self,
        settings: LoggingConfig,
        output_dir: Path,
        run_config: Mapping[str, Any] | None = None,
        keep_through: int | None = None,
    ) -> None:
        self.output_dir = Path(output_dir)
        self.output_dir.mkdir(parents=True, exist_ok=True)
        self._metrics = MetricsFile(self.output_dir / METRICS_FILE, keep_through)
        self._wandb: Any = None  # the module, only when imported
        self._run: Any = None
        mode = os.environ.get("WANDB_MODE") or settings.wandb_mode
        if settings.wandb and mode != "disabled":
            self._start_wandb(settings, dict(run_config or {}), mode)

    @property
    def wandb_run(self) -> Any:
        """The wandb run, or None when wandb is off."""
        return self._run

    def _start_wandb(self, settings: LoggingConfig, run_config: dict[str, Any], mode: str) -> None:
        import wandb

        id_path = self.output_dir / RUN_ID_FILE
        if id_path.exists():  # a resumed run continues the same wandb run
            run_id = id_path.read_text().strip()
        else:
            run_id = "".join(secrets.choice(_ID_CHARS) for _ in range(8))
            id_path.write_text(run_id + "\n")
        self._wandb = wandb
        self._run = wandb.init(
            project=settings.project,
            name=settings.run_name or self.output_dir.resolve().name,
            dir=str(self.output_dir),
            config=run_config,
            id=run_id,
            resume="allow",
            mode=mode,
        )
        self._run.define_metric("step")
        self._run.define_metric("*", step_metric="step")

    def log(self, metrics: Mapping[str, float], step: int) -> None:
        """Append one line ``{"step", "time", **metrics}`` to metrics.jsonl (and to wandb)."""
        values = {key: _scalar(key, value) for key, value in metrics.items()}
        record = {"step": int(step), "time": time.time()}
        record.update({key: _json_number(value) for key, value in values.items()})
        self._metrics.write(record)
        if self._run is not None:
            self._run.log({"step": int(step), **values})

    def log_images(self, key: str, figures_or_paths: Iterable[Any], step: int) -> list[Path]:
        """Save matplotlib figures (or PIL images) as PNGs under ``media/KEY/``; log them all.

        Paths are logged as they are. Closing the figures is the caller's job.
        Returns the image files.
        """
        folder = self.output_dir / "media" / _slug(key)
        paths = []
        for index, item in enumerate(figures_or_paths):
            if isinstance(item, str | os.PathLike):
                paths.append(Path(item))
                continue
            folder.mkdir(parents=True, exist_ok=True)
            path = folder / f"step_{int(step):06d}_{index}.png"
            if hasattr(item, "savefig"):
                # A fixed canvas: wandb warns when the images of one key differ in size.
                item.savefig(path, dpi=100)
            else:
                item.save(path)
            paths.append(path)
        if self._run is not None and paths:
            images = [self._wandb.Image(str(path)) for path in paths]
            self._run.log({"step": int(step), key: images})
        return paths

    def log_table(
        self, key: str, columns: Sequence[str], rows: Sequence[Sequence[Any]], step: int
    ) -> None:
        """Append the rows (as objects with ``step``) to ``tables/KEY.jsonl``; log a wandb Table."""
        folder = self.output_dir / "tables"
        folder.mkdir(parents=True, exist_ok=True)
        with (folder / f"{_slug(key)}.jsonl").open("a", encoding="utf-8") as out:
            for row in rows:
                if len(row) != len(columns):
                    raise ValueError(f"table '{key}': a row has {len(row)} of {len(columns)} cells")
                out.write(
                    json.dumps(
                        {"step": int(step), **dict(zip(columns, row, strict=True))}, default=str
                    )
                )
                out.write("\n")
        if self._run is not None:
            table = self._wandb.Table(columns=list(columns), data=[list(row) for row in rows])
            self._run.log({"step": int(step), key: table})

    def finish(self, exit_code: int = 0) -> None:
        """Close metrics.jsonl and the wandb run (stopping wandb's service); idempotent."""
        if not self._metrics.closed:
            self._metrics.close()
        if self._run is not None:
            self._run.finish(exit_code=exit_code)
            # finish() only asks wandb's service to close the run; teardown waits until
            # its files are complete, so a resume or `wandb sync` right after sees them all.
            self._wandb.teardown(exit_code=exit_code)
            self._run = None

    def __enter__(self) -> Tracker:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.finish(exit_code=0 if exc_type is None else 1)
