"""Every figure block in README.md and docs/ is what its result file renders.

A quoted figure is rendered by ``tools/render_figures.py`` from a result file
under ``docs/results/`` (``r2dist.results``); editing a figure by hand, or a
result file without rendering, fails here.
"""

from __future__ import annotations

import importlib.util
import json
import re
import sys
from pathlib import Path

import pytest

from r2dist import results

TOOL = Path(__file__).resolve().parents[1] / "tools" / "render_figures.py"


def _tool():
    spec = importlib.util.spec_from_file_location("render_figures", TOOL)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


rf = _tool()
DOCS = rf.doc_files()


@pytest.mark.parametrize("path", DOCS, ids=[str(p.relative_to(rf.REPO)) for p in DOCS])
def test_every_figure_block_is_its_result_file_rendered(path):
    text = path.read_text()
    assert rf.render_text(text, str(path)) == text, "run python tools/render_figures.py"


def test_every_renderer_has_its_result_file_and_a_block():
    quoted = {name for p in DOCS for name in rf.blocks(p.read_text())}
    assert quoted == set(rf.RENDERERS)  # no block without a renderer, no renderer unused
    for source, _ in rf.RENDERERS.values():
        doc = results.load(rf.REPO / source)
        assert doc["commit"] and doc["date"] and doc["machine"]["cores"] >= 1


def test_a_figure_typed_by_hand_is_caught():
    readme = (rf.REPO / "README.md").read_text()
    quoted = rf.blocks(readme)["local_run"]
    assert "| 0.542 |" in quoted
    edited = readme.replace(quoted, quoted.replace("| 0.542 |", "| 0.540 |"))
    assert rf.render_text(edited) == readme


def test_an_unknown_block_is_refused():
    with pytest.raises(KeyError, match="nope"):
        rf.render_text("<!-- figures:nope -->\nx\n<!-- /figures:nope -->\n", "X.md")


def test_a_result_file_records_how_it_was_made(tmp_path):
    path = tmp_path / "r" / "bench.json"
    doc = results.write(path, {"speedup": 1.5}, command="python tools/bench_x.py --quick")
    assert json.loads(path.read_text()) == doc == results.load(path)
    assert doc["command"] == "python tools/bench_x.py --quick" and doc["figures"] == {"speedup": 1.5}
    assert len(doc["commit"].split("+")[0]) >= 7 and doc["date"][:2] == "20"
    m = doc["machine"]
    assert m["cores"] >= 1 and m["cpu"] and m["python"].count(".") == 2
    assert set(m["packages"]) <= set(results.PACKAGES) and "torch" in m["packages"]
    path.write_text(json.dumps({"figures": {}}))
    with pytest.raises(ValueError, match="missing command, commit, date, machine"):
        results.load(path)


@pytest.mark.parametrize("path", DOCS, ids=[str(p.relative_to(rf.REPO)) for p in DOCS])
def test_a_paired_difference_quoted_in_prose_is_one_of_the_files_blocks(path):
    """``+0.128 ± 0.019`` outside a block must be a figure some block of the file renders."""
    text = path.read_text()
    rendered = " ".join(" ".join(rf.blocks(text).values()).replace("−", "-").split())
    prose = " ".join(rf.BLOCK.sub("", text).replace("−", "-").split())
    for figure in re.findall(r"[+-]?\d+\.\d+ ± \d+\.\d+", prose):
        assert figure in rendered or figure.lstrip("+") in rendered, figure
