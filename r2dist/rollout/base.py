"""What every rollout engine takes and returns (HF generate on CPU, vLLM on GPU)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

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
    """One response: its tokens (closing end token included when emitted) and text.

    ``logprobs`` are the behaviour policy's: log p of each sampled token under the
    distribution the sampler drew it from (softmax(logits / T), vision tokens
    suppressed). ``version`` is the engine's weight version when the generation
    started: an asynchronous learner reads both to correct for staleness
    (docs/method.md §3, "Stale batches").
    """

    token_ids: list[int]
    text: str
    finished: bool  # False when cut by max_new_tokens
    logprobs: list[float] | None = None
    version: int = 0


class RolloutEngine(Protocol):
    """A generation engine that owns its weight sync.

    The four sync calls are those of vLLM's weight-transfer API (the HF engine
    implements them over r2dist's CPU backends, ``r2dist.sync.receivers``);
    r2dist adds the version: ``start_weight_update`` refuses a version that is not
    newer than ``weight_version``, and ``finish_weight_update`` records it.
    """

    weight_version: int

    def generate(
        self, prompts: Sequence[EncodedPrompt], n: int, params: SamplingParams
    ) -> list[list[Generation]]:
        """``n`` responses per prompt, prompt-major: result[i][j] is sample j of prompt i."""
        ...

    def sleep(self) -> None:
        """With ``rollout.sleep_when_idle``: free the device for the learner phase (vLLM's
        level 2: weights and KV cache discarded; only a sync brings weights back).
        Called by the controller when the learner phase begins, never between the
        ``generate`` calls of one phase (evaluation chunks)."""
        ...

    def shutdown(self) -> None:
        """Release the device and wait until it is free (vLLM: its engine processes have
        exited), so that an engine built next on the same GPU measures free memory."""
        ...

    def load_weights(self, weights: Mapping[str, torch.Tensor], version: int) -> None:
        """In-process sync: the learner's weights (HF state-dict names) in this process."""
        ...

    def init_weight_transfer_engine(self, init_info: dict[str, Any]) -> None:
        """Join the sender named in ``init_info`` (once per learner group)."""
        ...

    def start_weight_update(self, version: int) -> None: ...

    def update_weights(self, update_info: dict[str, Any]) -> None:
        """Load one chunk of the sync in progress."""
        ...

    def finish_weight_update(self, version: int) -> None: ...
