"""What every rollout engine takes and returns (HF generate on CPU, vLLM on GPU)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

import torch

from r2dist.models.processor import EncodedPrompt


@dataclass(frozen=True)
class SamplingParams:
    temperature: float = 1.0
    top_p: float = 1.0
    max_new_tokens: int = 256
    greedy: bool = False
    seed: int = 0


@dataclass
class Generation:
    """One response: its tokens (closing end token included when emitted) and text."""

    token_ids: list[int]
    text: str
    finished: bool  # False when cut by max_new_tokens


class RolloutEngine(Protocol):
    def generate(
        self, prompts: Sequence[EncodedPrompt], n: int, params: SamplingParams
    ) -> list[list[Generation]]:
        """``n`` responses per prompt, prompt-major: result[i][j] is sample j of prompt i."""
        ...

    def load_weights(self, weights: Mapping[str, torch.Tensor]) -> None:
        """Replace the engine's weights by the learner's (names as in the HF state dict)."""
        ...
