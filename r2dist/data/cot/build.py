"""Build a CoT dataset: teach, validate, keep; resumable and crash-safe.

A teacher run over thousands of samples against a remote endpoint takes hours,
so each finished row is made durable on its own (image, then one fsync'd line)
and a rerun skips every id already decided (kept or rejected). Failed rows
(endpoint errors) are retried by the next run; ``failed.jsonl`` lists the ids
that failed in the latest attempt.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import threading
from collections import Counter
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from r2dist.data.cot.http_client import EndpointError
from r2dist.data.cot.template import template_cot
from r2dist.data.cot.validate import check_answer, validate_cot_rules
from r2dist.data.io import (
    SAMPLES_FILE,
    Dataset,
    DatasetError,
    DatasetWriter,
    iter_jsonl,
    load_dataset,
)
from r2dist.data.prompts import format_response
from r2dist.data.schema import Sample
from r2dist.driving.answer import strict_response
from r2dist.durable import fsync_file

REJECTED_FILE = "rejected.jsonl"
FAILED_FILE = "failed.jsonl"
_MIME = {"png": "image/png", "jpg": "image/jpeg", "jpeg": "image/jpeg"}

Teacher = Callable[[Sample, bytes, str], str]
Validator = Callable[[Sample, bytes, str, str], tuple[bool, str]]


class TemplateTeacher:
    """The template CoT of ``style`` as a full response."""

    def __init__(self, style: str = "full", decimals: int = 2) -> None:
        self.style, self.decimals = style, decimals

    def __call__(self, sample: Sample, image: bytes, mime: str) -> str:
        return format_response(
            template_cot(sample, self.style, self.decimals), sample.future, self.decimals
        )


class RulesValidator:
    def __init__(self, decimals: int = 2, expect_sections: int = 4) -> None:
        self.decimals, self.expect_sections = decimals, expect_sections

    def __call__(self, sample: Sample, image: bytes, mime: str, response: str) -> tuple[bool, str]:
        return validate_cot_rules(sample, response, self.decimals, self.expect_sections)


@dataclass
class BuildResult:
    total: int = 0  # input samples considered (after --limit)
    already: int = 0  # decided by an earlier run
    kept: int = 0
    rejected: Counter[str] = field(default_factory=Counter)  # by reason kind
    failed: Counter[str] = field(default_factory=Counter)

    def summary(self) -> str:
        lines = [f"kept {self.kept} (plus {self.already} decided by earlier runs, of {self.total})"]
        lines.append(f"rejected {sum(self.rejected.values())}")
        lines += [f"  {n:6d}  {k}" for k, n in self.rejected.most_common()]
        lines.append(f"failed {sum(self.failed.values())}")
        lines += [f"  {n:6d}  {k}" for k, n in self.failed.most_common()]
        return "\n".join(lines)


def reason_kind(reason: str) -> str:
    """Group reasons for the summary: numbers become '#', a judge's prose is cut."""
    if reason.startswith("judge score"):
        return "judge score below threshold"
    return re.sub(r"[-+]?\d+(?:\.\d+)?", "#", reason)[:100]


def _repair_tail(path: Path) -> None:
    """Drop a partial last line left by a crash, so the file parses and appends cleanly."""
    if not path.exists() or path.stat().st_size == 0:
        return
    data = path.read_bytes()
    if not data.endswith(b"\n"):
        with path.open("r+b") as fh:
            fh.truncate(data.rfind(b"\n") + 1)


def _ids(path: Path) -> set[str]:
    return {str(obj.get("id")) for _, obj in iter_jsonl(path)} if path.exists() else set()


def _drop_ids(path: Path, ids: set[str]) -> None:
    """Rewrite ``path`` without the rows of ``ids`` (atomically: temp file, then rename)."""
    if not path.exists():
        return
    keep = [obj for _, obj in iter_jsonl(path) if str(obj.get("id")) not in ids]
    tmp = path.with_suffix(".tmp")
    with tmp.open("w", encoding="utf-8") as fh:
        fh.writelines(json.dumps(obj, ensure_ascii=False) + "\n" for obj in keep)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


class _Sink:
    """The three output files; every write is one durable line under one lock."""

    def __init__(self, out_dir: Path) -> None:
        self.writer = DatasetWriter(out_dir, append=True)
        self.lock = threading.Lock()
        self.out_dir = out_dir

    def __enter__(self) -> _Sink:
        self.writer.__enter__()
        self._sync_fd = os.open(self.writer.path, os.O_RDONLY)
        self._rejected = (self.out_dir / REJECTED_FILE).open("a", encoding="utf-8")
        self._failed = (self.out_dir / FAILED_FILE).open("a", encoding="utf-8")
        return self

    def __exit__(self, *exc: object) -> None:
        self._rejected.close()
        self._failed.close()
        os.close(self._sync_fd)
        self.writer.close()

    def keep(self, sample: Sample, image: bytes, ext: str) -> None:
        with self.lock:
            written = self.writer.add(sample, image, ext)
            fsync_file(self.out_dir / written.image)
            os.fsync(self._sync_fd)  # fsync syncs the file, whichever descriptor names it

    def reject(self, row: dict[str, Any]) -> None:
        self._line(self._rejected, row)

    def fail(self, row: dict[str, Any]) -> None:
        self._line(self._failed, row)

    def _line(self, fh: Any, row: dict[str, Any]) -> None:
        with self.lock:
            fh.write(json.dumps(row, ensure_ascii=False) + "\n")
            fh.flush()
            os.fsync(fh.fileno())


def _process(
    sample: Sample, ds: Dataset, teacher: Teacher, validator: Validator, sink: _Sink, decimals: int
) -> tuple[str, str]:
    """Teach, validate and record one sample; returns (outcome, reason)."""
    path = ds.image_path(sample)  # inside the input dataset: nothing else is read or sent
    ext = path.suffix.lower().lstrip(".") or "png"
    image = path.read_bytes()
    mime = _MIME.get(ext, "application/octet-stream")
    try:
        response = teacher(sample, image, mime)
        # Whatever the validator, a kept row must parse and end in the true answer.
        reason = check_answer(sample, response, decimals)
        ok = not reason
        if ok:
            ok, reason = validator(sample, image, mime, response)
    except EndpointError as e:
        sink.fail({"id": sample.id, "reason": str(e)})
        return "failed", str(e)
    if not ok:
        sink.reject({"id": sample.id, "reason": reason, "response": response})
        return "rejected", reason
    think = strict_response(response)[0].strip()  # type: ignore[index]  # checked above
    sink.keep(dataclasses.replace(sample, cot=think), image, ext)
    return "kept", reason


def build_cot(
    in_dir: str | Path,
    out_dir: str | Path,
    teacher: Teacher,
    validator: Validator,
    *,
    workers: int = 1,
    limit: int | None = None,
    decimals: int = 2,
    progress: bool = True,
) -> BuildResult:
    """Write ``out_dir``: the kept samples of ``in_dir[:limit]`` with ``cot`` set.

    ``decimals``: the precision answers are printed with (the answer check's tolerance).

    Raises DatasetError for a malformed input or output dataset (an image path
    leaving the input directory included: nothing is read, copied or sent then).
    """
    ds = load_dataset(in_dir)
    out = Path(out_dir)
    if out.resolve() == ds.root.resolve():
        raise DatasetError("output directory is the input directory", path=out)
    out.mkdir(parents=True, exist_ok=True)
    for name in (SAMPLES_FILE, REJECTED_FILE, FAILED_FILE):
        _repair_tail(out / name)
    samples = ds.samples if limit is None else ds.samples[:limit]
    done = _ids(out / SAMPLES_FILE) | _ids(out / REJECTED_FILE)
    pending = [s for s in samples if s.id not in done]
    _drop_ids(out / FAILED_FILE, {s.id for s in pending})  # retried now; re-recorded if they fail
    result = BuildResult(total=len(samples), already=len(samples) - len(pending))
    with (
        _Sink(out) as sink,
        ThreadPoolExecutor(max_workers=max(1, workers)) as pool,
        tqdm(total=len(pending), disable=not progress, unit="sample") as bar,
    ):
        futures = [
            pool.submit(_process, s, ds, teacher, validator, sink, decimals) for s in pending
        ]
        try:
            for fut in as_completed(futures):
                outcome, reason = fut.result()
                if outcome == "kept":
                    result.kept += 1
                else:
                    getattr(result, outcome)[reason_kind(reason)] += 1
                bar.update()
        except BaseException:
            for f in futures:
                f.cancel()
            raise
    return result
