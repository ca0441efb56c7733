"""Every metric name is spelled in ``r2dist/tracking/keys.py`` and nowhere else in the
package: a name written twice drifts apart (``reward/mean`` beside ``reward/total/mean``)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import r2dist
from r2dist.tracking import keys

PACKAGE = Path(r2dist.__file__).parent
KEYS_FILE = Path(keys.__file__)


def _strings(tree: ast.AST) -> list[tuple[int, str]]:
    """Each string literal's line and text, an f-string by its leading literal part;
    docstrings left out (they may name a metric to explain it)."""
    docstrings = {
        id(node.body[0].value)
        for node in ast.walk(tree)
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef)
        and node.body
        and isinstance(node.body[0], ast.Expr)
        and isinstance(node.body[0].value, ast.Constant)
    }
    parts = {id(v) for node in ast.walk(tree) if isinstance(node, ast.JoinedStr) for v in node.values}
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.JoinedStr) and node.values and isinstance(node.values[0], ast.Constant):
            found.append((node.lineno, str(node.values[0].value)))
        elif (
            isinstance(node, ast.Constant)
            and isinstance(node.value, str)
            and id(node) not in docstrings
            and id(node) not in parts
        ):
            found.append((node.lineno, node.value))
    return found


def families() -> set[str]:
    """The first segment of every name keys.py spells (``actor``, ``timing_s``, ...)."""
    names = [text for _, text in _strings(ast.parse(KEYS_FILE.read_text()))]
    return {m.group(1) for text in names if (m := re.match(r"([a-z_]+)/", text))}


def metric_literals(source: str, known: set[str]) -> list[tuple[int, str]]:
    """The literals of ``source`` that begin like a metric name of a known family."""
    pattern = re.compile(rf"({'|'.join(map(re.escape, sorted(known)))})/")
    return [(line, text) for line, text in _strings(ast.parse(source)) if pattern.match(text)]


def test_the_families_are_those_of_the_charts():
    assert {"actor", "sft", "reward", "response_length", "timing_s", "async", "perf", "eval"} <= families()


def test_the_scan_finds_a_metric_literal_and_passes_other_paths():
    source = (
        '"""Logs reward/mean (a docstring may name it)."""\n'
        'metrics = {"reward/mean": 1.0}\n'
        'peaks = {f"perf/max_memory_allocated_gb/{phase}": 2.0}\n'
        'out = "outputs/run"; mime = "image/png"; unit = "m/s"\n'
    )
    found = sorted(metric_literals(source, families()))
    assert found == [(2, "reward/mean"), (3, "perf/max_memory_allocated_gb/")]


def test_no_metric_name_is_spelled_outside_keys():
    known = families()
    found = [
        f"{path.relative_to(PACKAGE.parent)}:{line}: {text!r}"
        for path in sorted(PACKAGE.rglob("*.py"))
        if path != KEYS_FILE
        for line, text in metric_literals(path.read_text(), known)
    ]
    assert not found, "metric names outside r2dist/tracking/keys.py (name them there):\n" + "\n".join(found)
