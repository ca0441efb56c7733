"""Samples and their encoded prompts, held by each worker.

Workers load the datasets themselves from their paths and receive only
``(split, ids)`` per step: images never travel through the driver, and each
worker re-processes images locally (with a cache), as EasyR1 does.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from functools import lru_cache
from pathlib import Path

from PIL import Image

from r2dist.config import DataConfig
from r2dist.data.io import Dataset, load_dataset
from r2dist.data.prompts import build_messages, sft_response
from r2dist.data.schema import Sample
from r2dist.models.processor import EncodedPrompt, VisionTextProcessor


class SampleStore:
    """``split -> Dataset`` plus prompt encoding for one processor."""

    def __init__(
        self,
        splits: Mapping[str, str | Path],
        data_cfg: DataConfig,
        processor: VisionTextProcessor | None = None,
    ):
        self.datasets: dict[str, Dataset] = {
            name: load_dataset(path) for name, path in splits.items()
        }
        self._by_id = {name: ds.by_id() for name, ds in self.datasets.items()}
        self.data_cfg = data_cfg
        self.processor = processor
        self._encode_cached = lru_cache(maxsize=8192)(self._encode_one)
        # An SFT run reads every sample once an epoch: its target's tokens are made once.
        self._target_ids_cached = lru_cache(maxsize=8192)(self._target_ids_one)

    def samples(self, split: str, ids: Sequence[str]) -> list[Sample]:
        table = self._by_id[split]
        return [table[i] for i in ids]

    def ids(self, split: str) -> list[str]:
        return [s.id for s in self.datasets[split].samples]

    def messages(self, sample: Sample) -> list[dict]:
        d = self.data_cfg
        return build_messages(sample, d.prompt_style, d.decimals, d.scene_hints)

    def sft_target(self, sample: Sample) -> str:
        return sft_response(sample, self.data_cfg.cot_style, self.data_cfg.decimals)

    def sft_target_ids(self, split: str, ids: Sequence[str]) -> list[list[int]]:
        """The SFT targets of ``ids`` as response token ids (closed by the end token)."""
        return [list(self._target_ids_cached(split, i)) for i in ids]  # copies: the cache's stay intact

    def _target_ids_one(self, split: str, sample_id: str) -> list[int]:
        return self._processor().encode_response(self.sft_target(self._by_id[split][sample_id]))

    def encode(self, split: str, ids: Sequence[str]) -> list[EncodedPrompt]:
        return [self._encode_cached(split, i) for i in ids]

    def _encode_one(self, split: str, sample_id: str) -> EncodedPrompt:
        sample = self._by_id[split][sample_id]
        with Image.open(self.datasets[split].root / sample.image) as image:
            return self._processor().encode_prompt(self.messages(sample), image)

    def _processor(self) -> VisionTextProcessor:
        """The processor encoding needs (a store for samples alone has none)."""
        if self.processor is None:
            raise RuntimeError("this SampleStore has no processor")
        return self.processor
