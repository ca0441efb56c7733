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
    cell = re.search(r"\| (\d\.\d{3}) \|", quoted).group(0)  # the table's first three-decimal cell
    typed = cell[:-3] + str((int(cell[-3]) + 1) % 10) + cell[-2:]  # its last digit changed
    edited = readme.replace(quoted, quoted.replace(cell, typed, 1))
    assert edited != readme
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


# ---------------------------------------------------------------------------
# A measured figure in prose (a time, a size, a speed ratio, a rate) must be in
# a rendered block: the scanner below finds every one outside blocks and code.

_NUM = r"~?\d+(?:,\d{3})*(?:\.\d+)?(?:\s?[–-]\s?\d+(?:\.\d+)?)?"
MEASURED = re.compile(
    rf"(?<![\w.`/=±−-]){_NUM}\s?(?:M\s)?(?:"
    r"(?:ms|s|min|minutes?|seconds?|h|hours?|GB|MB|GiB|MiB)(?![\w/²³.]|\.\w)"  # time, size
    r"|[x×](?!\s?[\dA-Z])"  # a ratio (not "8 × 6", "8 x A100": products, sizes)
    r"|(?:tokens|samples|responses|steps)/s)"  # a rate
)

# Not measurements. Each: a pattern over the figure and its line, and why.
ALLOWED = [
    # the waypoint clock (docs/method.md §1): 0.5 s steps, 2.5 s of history, the 3 s horizon
    r"(?<![\d.])(?:0|0\.5|1|1\.0|2|2\.0|2\.5|3|3\.0) s\b",
    # the synthetic simulator's and nuScenes loader's constants (docs/data.md, docs/nuscenes.md)
    r"(?:at|within) (?:50 ms|0\.5 s)|headway 1\.5 s|\d(?:\.\d)? s × v|~0\.5 s apart",
    # a bound, not a result: an aim, a limit or a threshold ("aim ≥ 1.3×", "ray <= 1.15 x local")
    r"(?:[≥≤<>]=?|at most|under|over) ~?\d[\d.]*\s?(?:[x×]|MiB|GiB)",
    # hardware and sizes of things (a GPU's memory, a node's request, a tensor, the sync buckets)
    r"\d+ GB GPU|H100 80 ?GB|A100 80 GB|900 GiB, 64 GiB|buckets? of 64 MB|64 MB buckets"
    r"|\b(?:10|100) MB(?:,| and)|\b1 GB[):]|64 MiB alone|1,039\.5 MiB embedding|15(?:\.4)? GiB",
    # arithmetic: a step's tokens and log-probs at the paper's batch (README, the driver)
    r"about 1 MB at the paper's",
    # settings: sft_continued's learning-rate restart (README), the synthetic renderer's 2×
    # supersampling and its traffic light drawn at 3× real size (docs/data.md)
    r"\b10x where|\b[23]× (?:and|real)",
]
# whole sections that are arithmetic from model sizes, not measurements
ALLOWED_SECTIONS = {("docs/gpu.md", "## Memory budget per GPU (H100 80 GB)")}

_FENCE = re.compile(r"^```.*?^```", re.DOTALL | re.MULTILINE)
_CODE = re.compile(r"`[^`\n]*`")


def _prose(text: str, name: str = "") -> list[tuple[int, str]]:
    """(line number, line) of the prose: no figure blocks, code blocks or inline code."""
    keep = lambda m: "\n" * m.group().count("\n")  # noqa: E731
    text = _FENCE.sub(keep, rf.BLOCK.sub(keep, text))
    lines, section, previous = [], "", ""
    for i, line in enumerate(text.splitlines(), 1):
        if line.startswith("#"):
            section = line.strip()
        indented = line.startswith("    ") and (not previous.strip() or previous.startswith("    "))
        previous = line if (indented or not line.strip()) else "x"
        if indented or (name, section) in ALLOWED_SECTIONS:
            continue
        lines.append((i, _CODE.sub("``", line)))
    return lines


def unsourced(text: str, name: str = "") -> list[str]:
    """Each measured figure in ``text``'s prose that no allowlist entry excuses."""
    found, lines = [], _prose(text, name)
    for (i, line), (j, after) in zip(lines, lines[1:] + [(0, "")], strict=True):
        # a line with the start of the next one, so "about 2\nminutes" is one figure
        both = line + " " + after.strip() if j == i + 1 else line
        spans = [a.span() for p in ALLOWED for a in re.finditer(p, both)]
        for m in MEASURED.finditer(both):
            if m.start() < len(line) and not any(a <= m.start() < b for a, b in spans):
                found.append(f"{name}:{i}: {m.group()!r} in {line.strip()!r}")
    return found


@pytest.mark.parametrize("path", DOCS, ids=[str(p.relative_to(rf.REPO)) for p in DOCS])
def test_every_measured_figure_in_prose_is_in_a_rendered_block(path):
    found = unsourced(path.read_text(), str(path.relative_to(rf.REPO)))
    hint = "render it from a result file, or say 'not yet measured':\n"
    assert not found, hint + "\n".join(found)


@pytest.mark.parametrize(
    "planted",
    ["A GRPO step takes about 5.2 s here.", "The env is 6.6 GB and builds in ~5 min.",
     "r2dist is 1.16x faster", "it reaches 120 tokens/s", "in 15 to 30 s", "6-10 s a kill",
     "builds in about 2\nminutes"],
)  # fmt: skip
def test_the_scanner_catches_a_planted_figure(planted):
    readme = (rf.REPO / "README.md").read_text()
    assert not unsourced(readme, "README.md")
    assert unsourced(readme + "\n" + planted + "\n", "README.md")
    end = "<!-- /figures:local_run -->"
    inside = readme.replace(end, planted + "\n" + end)
    assert not unsourced(inside + "\n```\n" + planted + "\n```\n", "README.md")


# vehicle dimensions (docs/data.md, docs/method.md): constants of the synthetic world and nuScenes
ALLOWED_DECIMALS = {"2.588", "4.084", "4.588"}


@pytest.mark.parametrize("path", DOCS, ids=[str(p.relative_to(rf.REPO)) for p in DOCS])
def test_a_three_decimal_figure_in_prose_is_one_of_the_files_blocks(path):
    """``0.542 against 0.450`` outside a block must be figures some block of the file renders."""
    text = path.read_text()
    rendered = set(re.findall(r"\d+\.\d{3}", " ".join(rf.blocks(text).values())))
    for _, line in _prose(text):
        for figure in re.findall(r"(?<![\d.])\d+\.\d{3}(?![\d])", line):
            assert figure in rendered | ALLOWED_DECIMALS, f"{figure} in {line.strip()!r}"


def _arm(l2_avg: float) -> dict:
    return {"figures": {"l2_avg": l2_avg}}


def _contrast(a: str, b: str, seed_means: list[float], robust: bool) -> dict:
    per_seed = [{"mean": m, "se": 0.01} for m in seed_means]
    mean = sum(seed_means) / len(seed_means)
    return {"a": a, "b": b, "l2_m": {"mean": mean, "se": 0.02, "robust": robust, "per_seed": per_seed}}


@pytest.mark.parametrize(
    ("seed_means", "robust", "answer"),
    [([-0.05, -0.04, -0.06], True, "yes: `grpo_b` beats `sft_b`"),
     ([0.05, 0.04, 0.06], True, "no: `sft_b` beats `grpo_b`"),
     ([-0.05, 0.04, -0.06], False, "not shown: the 3 seeds do not all agree")],
)  # fmt: skip
def test_the_rl_vs_sft_verdict_pairs_the_better_arm_of_each_side(seed_means, robust, answer):
    """The better arm of each side has the lower mean L2 (grpo_b 0.20 < grpo_a 0.22; sft_b
    0.19 < sft_a 0.25); only their contrast decides, and only when every seed agrees."""
    report = {
        "variants": {"grpo_a": _arm(0.22), "grpo_b": _arm(0.20), "sft_a": _arm(0.25), "sft_b": _arm(0.19)},
        "contrasts": {f"{a}_vs_{b}": _contrast(a, b, [9.0, 9.0, 9.0], True)
                      for a in ("grpo_a", "grpo_b") for b in ("sft_a", "sft_b")},
    }  # fmt: skip
    report["contrasts"]["grpo_b_vs_sft_b"] = _contrast("grpo_b", "sft_b", seed_means, robust)
    assert rf.better_arms(report) == ("grpo_b", "sft_b")
    text = rf.verdict(report)
    assert answer in text and "+9.000" not in text
    assert " / ".join(f"{m:+.3f} ± 0.010" for m in seed_means) in text


def test_the_sweep_agreement_lists_each_variant_under_its_call():
    """Each variant with a paper figure goes under the paper's direction it reproduced,
    contradicted or left within the noise, with its seed count (and, within the noise,
    which way every seed went when all agree); one without a paper figure is left out."""
    def variant(agrees, seeds=(0, 1, 2), mean=0.01, robust=False, paper="↑"):
        l2 = {"mean": mean, "robust": robust}
        return {"agrees": agrees, "seeds": list(seeds), "paper_direction": paper, "vs_baseline": {"l2_m": l2}}

    report = {
        "baseline": "sft_grpo",
        "variants": {
            "sft_grpo": variant(None), "no_pos": variant("yes"), "G6": variant("no"),
            "no_ste": variant("n.s.", seeds=[0]), "G2": variant("n.s.", robust=True),
            "G4": variant("n.s.", mean=-0.02, robust=True), "sft_continued": variant(None),
        },
    }  # fmt: skip
    lines = rf.sweep_agreement({"figures": report}).splitlines()
    assert lines[0].startswith("Of the 5 variants with a paper figure, against `sft_grpo`")
    assert lines[1].endswith("in the paper's direction: `no_pos` (3 seeds)")
    assert lines[2].endswith("against the paper's direction: `G6` (3 seeds)")
    assert lines[3].endswith(
        "within the noise after Holm: `no_ste` (1 seed), `G2` (3 seeds, robust ↑: as the paper), "
        "`G4` (3 seeds, robust ↓: against the paper)"
    )
    assert "sft_continued" not in "\n".join(lines)
