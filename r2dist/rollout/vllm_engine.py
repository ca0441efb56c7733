"""Rollouts with vLLM on GPUs: the same ``RolloutEngine`` interface as the HF engine.

The only module that imports vLLM, and only when an engine is built: a CPU
install imports it never (``rollout.engine=hf`` there). Images go in as the
resized image rebuilt from the prompt's patches (see ``vllm_inputs``), so vLLM
and the learner see the same pixels and the same number of image tokens.

Colocated with the learner (``rollout.sleep_when_idle``), the engine sleeps
when the controller's learner phase begins (``sleep``, level 2: weights and KV
cache dropped), wakes its weights alone to receive a sync, and wakes fully for
the next ``generate``. It never sleeps between the ``generate`` calls of one
phase (the evaluation's chunks, an evaluation and the next step's rollout): no
sync comes between them to bring the weights back.
Weights arrive through vLLM's own weight transfer: on GPUs vLLM's ``ipc`` (colocated)
or ``nccl``; on vLLM's CPU build r2dist's ``shm`` or ``broadcast``, registered with
vLLM as weight-transfer engines (``r2dist.sync.vllm_plugin``). The sender side is
``r2dist.sync`` either way; under ``runtime=local`` the learner's weights go through
the ``shm`` engine from this process.
"""

from __future__ import annotations

import logging
import os
import uuid
import weakref
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch

from r2dist import faults
from r2dist.config import Config
from r2dist.models.processor import EncodedPrompt, VisionTextProcessor
from r2dist.rollout.base import Generation, SamplingParams
from r2dist.rollout.engine_watchdog import EngineWatchdog, child_pids, started_processes
from r2dist.rollout.vllm_inputs import (
    prompt_seed,
    response_logprobs,
    sampling_kwargs,
    to_generations,
    vllm_prompt,
)
from r2dist.sync.backends import transfer_backend
from r2dist.sync.buckets import check_version, largest_bucket_bytes, pack, plan_for
from r2dist.sync.receivers import own_handle
from r2dist.sync.shared_memory import SharedBuffer, buffer_path
from r2dist.sync.vllm_plugin import VLLM_CPU_BACKENDS

log = logging.getLogger(__name__)

# Longest prompt the engine must hold: the authors' run script allows 16384.
MAX_PROMPT_TOKENS = 16384
INSTALL_HINT = (
    "rollout.engine=vllm needs the 'gpu' extra (vllm==0.34.0), which is not installed here: "
    "on a GPU node follow docs/gpu.md (pip install vllm==0.34.0, then pip install --no-deps -e .); "
    "machines without a GPU use rollout.engine=hf"
)


def import_vllm() -> Any:
    try:
        import vllm
    except ImportError as exc:
        raise ImportError(INSTALL_HINT) from exc
    return vllm


def max_model_len(model_path: str | Path, max_new_tokens: int) -> int:
    """Prompt budget + response budget, within the model's position range."""
    from transformers import AutoConfig

    cfg = AutoConfig.from_pretrained(str(model_path))
    text = getattr(cfg, "text_config", cfg)
    return min(int(text.max_position_embeddings), MAX_PROMPT_TOKENS + max_new_tokens)


def ensure_full_processor(model_dir: str | Path) -> bool:
    """Save the full Qwen2.5-VL processor into an r2dist export if it lacks one.

    vLLM loads ``Qwen2_5_VLProcessor`` (tokenizer + image + video processors);
    r2dist saves only the first two, since the video processor needs torchvision,
    which CPU machines lack. GPU nodes have it. Returns True when files were written.
    """
    from transformers import AutoTokenizer
    from transformers.models.qwen2_5_vl import Qwen2_5_VLProcessor
    from transformers.models.qwen2_vl import Qwen2VLImageProcessor, Qwen2VLVideoProcessor

    path = str(model_dir)
    try:
        Qwen2_5_VLProcessor.from_pretrained(path)
        return False
    except Exception as exc:  # any failure to load means: write it
        log.info("completing the processor files in %s for vLLM (%s)", path, exc)
    tokenizer = AutoTokenizer.from_pretrained(path)
    processor = Qwen2_5_VLProcessor(
        image_processor=Qwen2VLImageProcessor.from_pretrained(path),
        tokenizer=tokenizer,
        video_processor=Qwen2VLVideoProcessor(),
        chat_template=tokenizer.chat_template,
    )
    processor.save_pretrained(path)
    return True


def weight_transfer_backend(cfg: Config) -> str:
    """The vLLM weight-transfer engine this run's engines are built with."""
    if cfg.runtime == "local":
        return VLLM_CPU_BACKENDS["shm"]  # the learner is in this process: hand it a file
    backend = transfer_backend(cfg)
    return VLLM_CPU_BACKENDS.get(backend, backend)


def engine_environment(backend: str) -> dict[str, str]:
    """Variables vLLM's engine-core process needs for ``backend``.

    vLLM msgpack-encodes ``update_weights`` arguments for its engine-core process
    and refuses the ``type`` and ``torch.dtype`` objects inside CUDA IPC handles
    unless insecure serialization is allowed; the engine process is the trainer's
    own child here, so nothing untrusted is decoded.
    """
    return {"VLLM_ALLOW_INSECURE_SERIALIZATION": "1"} if backend == "ipc" else {}


def llm_kwargs(cfg: Config, model_path: str | Path, enforce_eager: bool = False) -> dict[str, Any]:
    """Everything r2dist passes to ``vllm.LLM`` (checked against vLLM's ``EngineArgs``
    by tools/check_vllm_api.py)."""
    r = cfg.rollout
    return dict(
        model=str(model_path),
        dtype=cfg.model.dtype,
        seed=cfg.seed,
        tensor_parallel_size=r.tensor_parallel_size,
        # The engine's workers are processes of this rollout actor, on the GPUs its
        # placement bundle holds (ray.num_gpus_per_rollout x TP): inside r2dist's placement
        # group vLLM would otherwise pick its Ray executor and ask for bundles of its own.
        distributed_executor_backend="mp",
        gpu_memory_utilization=r.gpu_memory_utilization,
        enable_sleep_mode=r.sleep_when_idle,
        enable_prefix_caching=True,
        max_model_len=max_model_len(model_path, r.max_new_tokens),
        limit_mm_per_prompt={"image": 1, "video": 0},
        weight_transfer_config={"backend": weight_transfer_backend(cfg)},
        enforce_eager=enforce_eager,
        # Behaviour log-probs as the learner computes them: log softmax of the model's
        # logits over the whole vocabulary, before top-p and the banned-token bias (the
        # "processed" ones are higher by the mass those remove, ~0.05 nats a token at
        # top_p 0.95). Untempered: validate refuses an asynchronous vLLM run at T != 1.
        logprobs_mode="raw_logprobs",
    )


class VLLMRolloutEngine:
    """One vLLM engine (``tensor_parallel_size`` GPUs) receiving weights by vLLM's transfer."""

    def __init__(
        self,
        cfg: Config,
        model_path: str | Path,
        processor: VisionTextProcessor,
        enforce_eager: bool = False,
        device_key: int = 0,
    ):
        vllm = import_vllm()
        if Path(model_path).is_dir():
            ensure_full_processor(model_path)
        kwargs = llm_kwargs(cfg, model_path, enforce_eager)
        self.backend = kwargs["weight_transfer_config"]["backend"]
        os.environ.update(engine_environment(self.backend))  # the engine core inherits it
        before = child_pids()
        self.llm = vllm.LLM(**kwargs)
        # A dead engine core leaves vLLM's client waiting without an error: end this
        # process instead (``engine_watchdog``); stopped before any deliberate shutdown.
        self._watchdog = EngineWatchdog(started_processes(before))
        weakref.finalize(self, self._watchdog.stop)
        self._sampling_params = vllm.SamplingParams
        self.processor = processor
        self.sleep_when_idle = cfg.rollout.sleep_when_idle
        self.weight_version = 0
        self.device_key = device_key  # placement bundle: picks this engine's shm handle
        self.bucket_bytes = int(cfg.ray.sync_bucket_mb * 2**20)
        self._asleep: set[str] = set()
        self._transfer_ready = False

    # ----------------------------------------------------------------- generation

    def generate(
        self, prompts: Sequence[EncodedPrompt], n: int, params: SamplingParams
    ) -> list[list[Generation]]:
        """``n`` samples per prompt, prompt-major, with each token's behaviour log-prob (the
        learner's quantity: ``llm_kwargs`` sets ``logprobs_mode``)."""
        self.wake_up()
        requests = [vllm_prompt(p, self.processor) for p in prompts]
        sampling = [
            self._sampling_params(
                **sampling_kwargs(params, n, prompt_seed(params.seed, i, n), self.processor)
            )
            for i in range(len(prompts))
        ]
        outputs = self.llm.generate(requests, sampling, use_tqdm=False)
        _check_prompt_lengths(outputs, prompts)
        return [to_generations(o.outputs, self.processor, self.weight_version) for o in outputs]

    def score(
        self, prompts: Sequence[EncodedPrompt], responses: Sequence[Sequence[int]]
    ) -> list[list[float]]:
        """Teacher-forced log p of each response token under the engine's weights."""
        self.wake_up()
        requests = [
            vllm_prompt(p, self.processor, r) for p, r in zip(prompts, responses, strict=True)
        ]
        params = self._sampling_params(max_tokens=1, temperature=0.0, prompt_logprobs=0)
        outputs = self.llm.generate(requests, params, use_tqdm=False)
        return [
            response_logprobs(o.prompt_logprobs, r) for o, r in zip(outputs, responses, strict=True)
        ]

    # ----------------------------------------------------------------- sleep mode

    def shutdown(self) -> None:
        """Stop vLLM's engine-core process and wait for it to exit (an engine built next
        on the same GPU would otherwise profile memory the old one still holds)."""
        self._watchdog.stop()
        self.llm.llm_engine.engine_core.shutdown()

    def sleep(self) -> None:
        """Level 2: weights and KV cache dropped (the colocated learner phase). The
        weights need no copy in CPU memory: the next sync overwrites them all."""
        if self.sleep_when_idle and not self._asleep:
            self.llm.sleep(level=2)
            self._asleep = {"weights", "kv_cache"}

    def wake_up(self, tags: Sequence[str] | None = None) -> None:
        wanted = set(tags) if tags is not None else set(self._asleep)
        todo = sorted(wanted & self._asleep)
        if todo:
            self.llm.wake_up(tags=todo)
            self._asleep -= set(todo)

    # ----------------------------------------------------------------- weight sync

    def load_weights(self, weights: Mapping[str, torch.Tensor], version: int) -> None:
        """An in-process sync (``runtime=local``): the weights go bucket by bucket through
        one shared-memory file into the ``r2dist_shm`` engine, across vLLM's process
        boundary like a Ray sync."""
        if self.backend != VLLM_CPU_BACKENDS["shm"]:
            raise RuntimeError(f"load_weights needs the r2dist_shm transfer; this engine has {self.backend}")
        if not self._transfer_ready:
            self.init_weight_transfer_engine({"backend": "shm"})
        named = [(name, t.detach().cpu()) for name, t in weights.items()]
        plan = plan_for(named, self.bucket_bytes)
        tensors = dict(named)
        buffer = SharedBuffer(buffer_path(uuid.uuid4().hex, self.device_key), largest_bucket_bytes(plan))
        try:
            self.start_weight_update(version)
            for spec in plan:
                handle = buffer.write(pack(spec, [tensors[n] for n in spec.names]))
                self.update_weights({"bucket": spec.as_plain(), "handles": {self.device_key: handle}})
            self.finish_weight_update(version)
        finally:
            buffer.close()

    def init_weight_transfer_engine(self, init_info: dict[str, Any]) -> None:
        self.llm.init_weight_transfer_engine({"init_info": init_info})
        self._transfer_ready = True

    def start_weight_update(self, version: int) -> None:
        check_version(version, self.weight_version)
        self.wake_up(["weights"])  # after sleep level 2 the weight memory is re-allocated here
        self.llm.start_weight_update()

    def update_weights(self, update_info: dict[str, Any]) -> None:
        faults.reached("rollout.sync_chunk")  # a chunk is in this process, not yet in the engine
        self.llm.update_weights({"update_info": self._engine_update_info(update_info)})

    def _engine_update_info(self, update_info: dict[str, Any]) -> dict[str, Any]:
        """What the engine-core process needs of a chunk: r2dist's CPU engines get their
        own handle or the version held (plain data: it crosses vLLM's msgpack boundary);
        vLLM's own engines get the chunk as sent."""
        if self.backend == VLLM_CPU_BACKENDS["shm"]:
            return {"bucket": update_info["bucket"], "handle": own_handle(update_info, self.device_key)}
        if self.backend == VLLM_CPU_BACKENDS["broadcast"]:
            return {**update_info, "current": self.weight_version}
        return update_info

    def finish_weight_update(self, version: int) -> None:
        self.llm.finish_weight_update(weight_version=str(version))
        # Cached KV blocks and image embeddings (vLLM keys the encoder's output by the
        # image's hash) were computed by the old weights.
        self.llm.reset_prefix_cache()
        self.llm.llm_engine.reset_encoder_cache()
        self.weight_version = version


def _check_prompt_lengths(outputs: Sequence[Any], prompts: Sequence[EncodedPrompt]) -> None:
    """vLLM must expand the image to as many tokens as the learner's processor did."""
    for out, prompt in zip(outputs, prompts, strict=True):
        got = len(out.prompt_token_ids or ())
        if got != len(prompt.input_ids):
            raise RuntimeError(
                f"vLLM read a {got}-token prompt where the learner's processor made "
                f"{len(prompt.input_ids)} tokens: the image processors disagree on the image size"
            )
