"""docs/architecture.md is the map of ``r2dist/``: checked against the package tree and
against every import in the source, so it cannot drift from the code."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

import r2dist

PACKAGE = Path(r2dist.__file__).parent
MAP = PACKAGE.parent / "docs" / "architecture.md"
README = PACKAGE.parent / "README.md"

Rules = dict[str, set[str]]


def parse_map(text: str) -> Rules:
    """Each row's unit (``algo`` for ``r2dist/algo/``, ``config`` for ``r2dist/config.py``)
    and the entries it may import (the backticked names of its last column)."""
    rules: Rules = {}
    for line in text.splitlines():
        row = re.fullmatch(r"\| `r2dist/(\w+)(/|\.py)` \|.*\| (.*) \|", line.strip())
        if row:
            assert row.group(1) not in rules, f"{row.group(1)} listed twice"
            rules[row.group(1)] = set(re.findall(r"`([\w.]+)`", row.group(3)))
    return rules


def units(package: Path) -> set[str]:
    """The packages (directories with an ``__init__.py``) and modules directly under r2dist/."""
    found = {p.parent.name for p in package.glob("*/__init__.py")}
    return found | {p.stem for p in package.glob("*.py") if p.name != "__init__.py"}


def _is_module(dotted: str, package: Path) -> bool:
    path = package.parent.joinpath(*dotted.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def imports(source: str, package: Path) -> list[tuple[int, str]]:
    """The r2dist modules ``source`` imports, by line, without the ``r2dist.`` prefix;
    ``from r2dist.a import b`` names ``a.b`` when ``b`` is a module."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names = [
                f"{node.module}.{a.name}" if _is_module(f"{node.module}.{a.name}", package) else node.module
                for a in node.names
            ]
        else:
            continue
        found += [(node.lineno, n.removeprefix("r2dist.")) for n in names if n.startswith("r2dist.")]
    return sorted(set(found))


def violations(package: Path, rules: Rules) -> list[str]:
    """Every import from one unit into another that its row does not allow."""
    out = []
    for path in sorted(package.rglob("*.py")):
        rel = path.relative_to(package)
        unit = rel.parts[0].removesuffix(".py")
        if unit == "__init__":
            continue
        for line, target in imports(path.read_text(), package):
            parts = target.split(".")
            if parts[0] == unit:
                continue
            allowed = rules.get(unit, set())
            if not any(".".join(parts[: len(e.split("."))]) == e for e in allowed):
                out.append(f"r2dist/{rel}:{line}: {unit} imports {target}")
    return out


def test_the_map_lists_every_package_and_module_and_nothing_else():
    rules = parse_map(MAP.read_text())
    tree = units(PACKAGE)
    assert sorted(tree - rules.keys()) == [], "in r2dist/ but not in docs/architecture.md"
    assert sorted(rules.keys() - tree) == [], "in docs/architecture.md but not in r2dist/"


def test_every_declared_import_names_something_that_exists():
    rules = parse_map(MAP.read_text())
    missing = {
        (unit, entry)
        for unit, entries in rules.items()
        for entry in entries
        if not _is_module(f"r2dist.{entry}", PACKAGE)
    }
    assert not missing


def test_every_import_is_one_the_map_allows():
    found = violations(PACKAGE, parse_map(MAP.read_text()))
    assert not found, "imports docs/architecture.md does not allow:\n" + "\n".join(found)


def test_the_readme_layout_points_at_the_map():
    layout = README.read_text().split("## Layout", 1)[1]
    assert "docs/architecture.md" in layout.split("\n## ", 1)[0]


@pytest.fixture
def tiny_tree(tmp_path: Path) -> Path:
    package = tmp_path / "r2dist"
    for name in ("low", "high"):
        (package / name).mkdir(parents=True)
        (package / name / "__init__.py").write_text("")
    (package / "__init__.py").write_text("")
    (package / "leaf.py").write_text("")
    (package / "low" / "util.py").write_text("from r2dist.leaf import x\n")
    (package / "high" / "main.py").write_text(
        "from r2dist.low import util\nfrom r2dist.high import other\n"
        "def f():\n    import r2dist.leaf\n"
    )
    return package


def test_the_checks_catch_a_missing_row_and_a_forbidden_import(tiny_tree: Path):
    table = "| `r2dist/leaf.py` | x | nothing |\n| `r2dist/low/` | x | `leaf` |\n"
    rules = parse_map(table)
    assert units(tiny_tree) - rules.keys() == {"high"}
    rules["high"] = {"low.schema"}  # one module of low, not the one high imports
    assert violations(tiny_tree, rules) == [
        "r2dist/high/main.py:1: high imports low.util",
        "r2dist/high/main.py:4: high imports leaf",  # a function-level import counts
    ]
    rules["high"] = {"low", "leaf"}
    assert violations(tiny_tree, rules) == []
