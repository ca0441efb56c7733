"""tools/bench_sft.py's input check: TRL's collated rows must be r2dist's, or the bench refuses.

Hand-built rows in the layout TRL 1.20's vision collator gives (flushed left, padded
right, ``-100`` off the completion); no TRL needed.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest
import torch

from r2dist.models.processor import EncodedPrompt

TOOLS = Path(__file__).resolve().parents[1] / "tools"


def _load():
    """tools/ is not a package: load the CLI module from its file (it imports bench_grpo beside it)."""
    sys.path.insert(0, str(TOOLS))
    try:
        spec = importlib.util.spec_from_file_location("bench_sft_tool", TOOLS / "bench_sft.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module  # its dataclasses look their module up there
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(TOOLS))
    return module


bench = _load()
IMG, PAD = 9, 0


def _prompt(ids: list[int], seed: int) -> EncodedPrompt:
    pixels = torch.randn(4, 6, generator=torch.Generator().manual_seed(seed))
    return EncodedPrompt(ids, pixels, torch.tensor([[1, 2, 2]]), [int(t == IMG) for t in ids], 2)


def _collated(prompts: list[EncodedPrompt], responses: list[list[int]]) -> dict:
    """One micro-batch as TRL's collator lays it out."""
    rows = [p.input_ids + r for p, r in zip(prompts, responses, strict=True)]
    # One more column of padding than needed, as pad_to_multiple_of may give.
    width = max(map(len, rows)) + 1
    ids = torch.full((len(rows), width), PAD)
    mask = torch.zeros_like(ids)
    labels = torch.full_like(ids, bench.IGNORE)
    for i, (p, row) in enumerate(zip(prompts, rows, strict=True)):
        ids[i, : len(row)] = torch.tensor(row)
        mask[i, : len(row)] = 1
        labels[i, len(p.input_ids) : len(row)] = torch.tensor(row[len(p.input_ids) :])
    return {
        "input_ids": ids,
        "attention_mask": mask,
        "labels": labels,
        "pixel_values": torch.cat([p.pixel_values for p in prompts]),
        "image_grid_thw": torch.cat([p.image_grid_thw for p in prompts]),
    }


PROMPTS = [
    _prompt([1, IMG, IMG, 2, 3], 0),
    _prompt([1, IMG, IMG, 4], 1),
    _prompt([1, IMG, IMG, 5, 6, 7], 2),
]
RESPONSES = [[11, 12, 99], [13, 99], [14, 15, 16, 99]]


def _step() -> list[dict]:
    """The step in two micro-batches: rows 0-1, then row 2."""
    return [_collated(PROMPTS[:2], RESPONSES[:2]), _collated(PROMPTS[2:], RESPONSES[2:])]


def test_same_rows_pass_and_give_the_prompt_shape():
    assert bench.check_same_rows(_step(), PROMPTS, RESPONSES) == (4, 6, 2)


def _token_differs(step):
    step[1]["input_ids"][0, 4] = 42


def _loss_on_the_prompt(step):
    step[0]["labels"][0, 4] = 3  # the last prompt token trained too (conversational-form drift)


def _extra_trained_token(step):
    step[0]["input_ids"][1, 6] = 10  # a newline after <|im_end|>, trained
    step[0]["attention_mask"][1, 6] = 1
    step[0]["labels"][1, 6] = 10


def _pixels_differ(step):
    step[0]["pixel_values"][5, 0] += 1.0


def _rows_reordered(step):
    step.reverse()


@pytest.mark.parametrize(
    "spoil",
    [_token_differs, _loss_on_the_prompt, _extra_trained_token, _pixels_differ, _rows_reordered],
)
def test_a_mismatch_is_refused(spoil):
    step = _step()
    spoil(step)
    with pytest.raises(bench.BenchError):
        bench.check_same_rows(step, PROMPTS, RESPONSES)


def test_a_missing_row_is_refused():
    with pytest.raises(bench.BenchError, match="2 rows"):
        bench.check_same_rows(_step()[:1], PROMPTS, RESPONSES)
