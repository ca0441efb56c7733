"""Result files: every figure the docs quote comes from one of these JSON files.

A result file records how its figures were made, so a reader can tell when, on
what and by which command, and whether the code has moved since::

    {"command": "...", "commit": "abc1234", "date": "2026-12-20",
     "machine": {"cores": 2, "cpu": "AMD EPYC", "python": "3.11.7",
                 "packages": {"torch": "2.13.0", ...}},
     "figures": {...}}

Benchmarks and figure-producing tools call ``write``; ``tools/render_figures.py``
renders the docs' tables from the files under ``RESULTS_DIR``.
"""

from __future__ import annotations

import datetime
import importlib.metadata
import json
import os
import platform
import shlex
import subprocess
import sys
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
RESULTS_DIR = REPO / "docs" / "results"
KEYS = ("command", "commit", "date", "machine", "figures")
# Recorded where installed: the packages whose versions move the figures.
PACKAGES = ("torch", "transformers", "deepspeed", "ray", "trl", "numpy", "vllm")


def default_path(name: str) -> Path:
    """``docs/results/NAME.json``: where a tool's result goes unless told otherwise."""
    return RESULTS_DIR / f"{name}.json"


def commit() -> str:
    """The short commit of the checkout, ``+dirty`` when tracked files differ from it."""
    def git(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(["git", "-C", str(REPO), *args], capture_output=True, text=True)

    head = git("rev-parse", "--short", "HEAD").stdout.strip() or "unknown"
    dirty = git("status", "--porcelain", "--untracked-files=no").stdout.strip()
    return f"{head}+dirty" if dirty else head


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo`` on Linux), else what ``platform`` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine() -> dict[str, Any]:
    """Cores, CPU model, Python and the versions of ``PACKAGES`` that are installed."""
    packages = {}
    for name in PACKAGES:
        try:
            packages[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            continue
    return {
        "cores": os.cpu_count(),
        "cpu": cpu_model(),
        "system": f"{platform.system()} {platform.machine()}",
        "python": platform.python_version(),
        "packages": packages,
    }


def command_line(argv: list[str] | None = None) -> str:
    """The command as typed: ``python tools/x.py ARGS`` (paths relative to the repository)."""
    argv = sys.argv if argv is None else argv
    script = Path(argv[0]).resolve()
    if script.is_relative_to(REPO):
        script = script.relative_to(REPO)
    return shlex.join(["python", str(script), *argv[1:]])


def record(figures: dict[str, Any], command: str | None = None) -> dict[str, Any]:
    """A result document for ``figures`` measured now, on this machine, at this commit."""
    return {
        "command": command or command_line(),
        "commit": commit(),
        "date": datetime.date.today().isoformat(),
        "machine": machine(),
        "figures": figures,
    }


def write(path: Path, figures: dict[str, Any], command: str | None = None) -> dict[str, Any]:
    """Write ``record(figures, command)`` to ``path`` and say where; returns the document."""
    doc = record(figures, command)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"result file: {path}", file=sys.stderr)
    return doc


def load(path: Path) -> dict[str, Any]:
    """A result document, refused with its path when a key of the format is missing."""
    doc = json.loads(Path(path).read_text())
    missing = [k for k in KEYS if k not in doc]
    if missing:
        raise ValueError(f"{path}: not a result file, missing {', '.join(missing)}")
    return doc
