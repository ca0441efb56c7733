"""Per-GPU memory of a GRPO layout, as arithmetic (docs/gpu.md prints these tables).

Learner (DeepSpeed ZeRO-3, bf16 mixed precision, Adam) keeps 16 bytes a
parameter sharded over its K ranks: bf16 weights (2) + bf16 gradients (2) +
fp32 master weights, Adam m and v (4 + 4 + 4). On top: the fp32 gradient of the
optimizer sub-group being stepped, the gathered layers ZeRO-3 keeps live, the
reference model (bf16, sharded like the policy when ZeRO-3 spans several ranks),
activations under gradient checkpointing and the logits of one micro-batch at
its response positions (bf16, with their gradient) plus the float32
log-softmax of one ``learner.logprob_chunk`` of them, which dominate at a 152k
vocabulary. vLLM takes ``gpu_memory_utilization`` of
the GPU: its weights, an activation/CUDA-graph reserve, and the rest as KV cache.

Estimates, not measurements: the per-layer activation term is the 34·T·H bytes
of Korthikanti et al. (2022) for bf16 with flash attention; the vLLM reserve
and the fixed CUDA/NCCL overhead are round figures. ``python -m
r2dist.gpu_memory_estimate`` prints the documented layouts.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

from r2dist.config import Config

GIB = 2**30
H100_80GB_GIB = 79.6  # what CUDA reports on an H100 80GB (81559 MiB)
CUDA_OVERHEAD_GIB = 3.0  # context, NCCL buffers, allocator fragmentation, per process group
VLLM_RESERVE_GIB = 3.0  # vLLM's profiled activation peak + CUDA graphs (7B-class)
VLLM_ASLEEP_GIB = 1.0  # what a sleeping engine keeps on the GPU (context, graph pools)
DS_SUB_GROUP = 1e9  # DeepSpeed stage3 sub_group_size: fp32 grads are made per sub-group
DS_MAX_LIVE = 1e9  # DeepSpeed stage3_max_live_parameters
PROMPT_TOKENS = 1536  # image (<= 512 tokens at max_pixels 401408) + the prompt text


@dataclass(frozen=True)
class ModelShape:
    name: str
    params: float  # every parameter, vision tower included
    layers: int  # text decoder layers
    hidden: int
    kv_heads: int
    head_dim: int
    vocab: int

    def kv_bytes_per_token(self, tensor_parallel: int = 1) -> int:
        """K and V, every layer, bf16: 2 x layers x kv_heads x head_dim x 2 bytes (per TP rank)."""
        heads = max(1, self.kv_heads // tensor_parallel)
        return 2 * self.layers * heads * self.head_dim * 2

    @property
    def largest_tensor_bytes(self) -> int:
        return self.vocab * self.hidden * 2  # the bf16 embedding (and an untied lm_head)


QWEN25_VL_7B = ModelShape("Qwen2.5-VL-7B", 8.29e9, 28, 3584, 4, 128, 152064)
QWEN25_VL_3B = ModelShape("Qwen2.5-VL-3B", 3.75e9, 36, 2048, 2, 128, 151936)
MODELS = {
    "Qwen/Qwen2.5-VL-7B-Instruct": QWEN25_VL_7B,
    "Qwen/Qwen2.5-VL-3B-Instruct": QWEN25_VL_3B,
}


@dataclass(frozen=True)
class Layout:
    """Where the learner ranks and vLLM engines sit on one node."""

    learner_ranks: int
    rollout_engines: int
    tensor_parallel: int
    colocated: bool
    gpu_memory_utilization: float
    bucket_bytes: int = 64 << 20

    @classmethod
    def from_config(cls, cfg: Config) -> Layout:
        r = cfg.rollout
        return cls(
            cfg.learner.num_ranks,
            r.num_workers,
            r.tensor_parallel_size,
            cfg.ray.colocate,
            r.gpu_memory_utilization,
            cfg.ray.sync_bucket_mb << 20,
        )

    @property
    def rollout_gpus(self) -> int:
        return self.rollout_engines * self.tensor_parallel

    @property
    def gpus(self) -> int:
        if self.colocated:
            return max(self.learner_ranks, self.rollout_gpus)
        return self.learner_ranks + self.rollout_gpus


@dataclass(frozen=True)
class Workload:
    group_size: int
    prompts_per_step: int
    micro_batch: int  # responses per learner forward
    prompt_tokens: int
    response_tokens: int
    reference: bool = True
    reference_sharded: bool = False
    logprob_chunk: int = 2048  # positions whose float32 log-softmax exists at a time

    @classmethod
    def from_config(cls, cfg: Config, prompt_tokens: int = PROMPT_TOKENS) -> Workload:
        return cls(
            cfg.rollout.group_size,
            cfg.grpo.prompts_per_step,
            cfg.grpo.micro_batch_size,
            prompt_tokens,
            cfg.rollout.max_new_tokens,
            reference=cfg.algorithm.kl_coef > 0,
            reference_sharded=_zero3_over_ranks(cfg),
            logprob_chunk=cfg.learner.logprob_chunk,
        )

    @property
    def seq_tokens(self) -> int:
        return self.prompt_tokens + self.response_tokens


def _zero3_over_ranks(cfg: Config) -> bool:
    """As ``Learner`` builds it: the reference is sharded when the policy is ZeRO-3 over >1 rank."""
    lc = cfg.learner
    return lc.backend == "deepspeed" and lc.zero_stage == 3 and lc.num_ranks > 1


def learner_lines(m: ModelShape, lay: Layout, w: Workload) -> dict[str, float]:
    """GiB per learner GPU at the peak of a training micro-step."""
    k = lay.learner_ranks
    shard = m.params / k
    tokens = w.micro_batch * w.seq_tokens
    responses = w.micro_batch * w.response_tokens  # the only positions given logits
    ref = 0.0 if not w.reference else 2 * m.params / (k if w.reference_sharded else 1)
    lines = {
        "bf16 weights (shard)": 2 * shard,
        "bf16 gradients (shard)": 2 * shard,
        "fp32 master + Adam m, v (shard)": 12 * shard,
        "fp32 gradients of one optimizer sub-group": 4 * min(shard, DS_SUB_GROUP),
        "ZeRO-3 gathered live layers": 2 * min(m.params, DS_MAX_LIVE),
        "reference model, bf16" + (" (shard)" if w.reference_sharded else ""): ref,
        "checkpointed layer inputs": m.layers * tokens * m.hidden * 2,
        "one layer recomputed": 34 * tokens * m.hidden,
        "response logits: bf16 + bf16 grad": 4 * responses * m.vocab,
        "fp32 log-softmax of one chunk": 8 * min(w.logprob_chunk, responses) * m.vocab,
    }
    out = {name: value / GIB for name, value in lines.items()}
    out["CUDA context, NCCL, fragmentation"] = CUDA_OVERHEAD_GIB
    return out


RESIDENT = (
    "bf16 weights (shard)",
    "bf16 gradients (shard)",
    "fp32 master + Adam m, v (shard)",
    "reference model, bf16",
    "reference model, bf16 (shard)",
    "CUDA context, NCCL, fragmentation",
)


def rollout_lines(
    m: ModelShape, lay: Layout, w: Workload, capacity: float = H100_80GB_GIB
) -> dict[str, float]:
    """GiB per vLLM GPU; the KV pool is what ``gpu_memory_utilization`` leaves."""
    tp = lay.tensor_parallel
    total = lay.gpu_memory_utilization * capacity
    weights = 2 * m.params / tp / GIB
    return {
        "vLLM weights, bf16": weights,
        "vLLM activations + CUDA graphs": VLLM_RESERVE_GIB,
        "vLLM KV cache pool": max(0.0, total - weights - VLLM_RESERVE_GIB),
    }


def kv_needed_gib(m: ModelShape, lay: Layout, w: Workload) -> float:
    """KV cache for every sequence an engine holds at once: its prompts x G x (prompt + response)."""
    seqs = -(-w.prompts_per_step // lay.rollout_engines) * w.group_size
    return seqs * w.seq_tokens * m.kv_bytes_per_token(lay.tensor_parallel) / GIB


@dataclass(frozen=True)
class Budget:
    """Per-GPU GiB of each phase that has its own peak."""

    phases: dict[str, dict[str, float]]
    kv_needed: float
    capacity: float

    def totals(self) -> dict[str, float]:
        return {phase: sum(lines.values()) for phase, lines in self.phases.items()}

    @property
    def peak(self) -> float:
        return max(self.totals().values())

    def problems(self) -> list[str]:
        out = [
            f"{phase}: {total:.1f} GiB > {self.capacity} GiB"
            for phase, total in self.totals().items()
            if total > self.capacity
        ]
        pools = [
            lines["vLLM KV cache pool"]
            for lines in self.phases.values()
            if "vLLM KV cache pool" in lines
        ]
        if pools and min(pools) < self.kv_needed:
            out.append(f"KV cache pool {min(pools):.1f} GiB < {self.kv_needed:.1f} GiB needed")
        return out


def budget(m: ModelShape, lay: Layout, w: Workload, capacity: float = H100_80GB_GIB) -> Budget:
    learner = learner_lines(m, lay, w)
    rollout = rollout_lines(m, lay, w, capacity)
    kv = kv_needed_gib(m, lay, w)
    if not lay.colocated:
        return Budget({"learner GPU": learner, "rollout GPU": rollout}, kv, capacity)
    resident = {k: v for k, v in learner.items() if k in RESIDENT}
    chunk = max(lay.bucket_bytes, m.largest_tensor_bytes) / GIB  # gathered, shared by IPC
    phases = {
        "training (vLLM asleep)": {**learner, "vLLM asleep": VLLM_ASLEEP_GIB},
        "weight sync": {
            **resident,
            "vLLM weights, bf16": rollout["vLLM weights, bf16"],
            "gathered chunk shared by CUDA IPC": chunk,
        },
        "rollout (learner idle)": {**resident, **rollout},
    }
    return Budget(phases, kv, capacity)


def budget_for_config(cfg: Config, model: ModelShape | None = None) -> Budget:
    shape = model or MODELS.get(cfg.model.name_or_path)
    if shape is None:
        raise KeyError(f"no model shape for '{cfg.model.name_or_path}'; pass one (see MODELS)")
    return budget(shape, Layout.from_config(cfg), Workload.from_config(cfg))


def markdown(title: str, b: Budget) -> str:
    """One table: a row per memory line, a column per phase, totals last."""
    phases = list(b.phases)
    names = list(dict.fromkeys(name for lines in b.phases.values() for name in lines))
    rows = [f"**{title}**", "", "| GiB per GPU | " + " | ".join(phases) + " |"]
    rows.append("|---|" + "---:|" * len(phases))
    for name in names:
        cells = [f"{b.phases[p][name]:.1f}" if name in b.phases[p] else "" for p in phases]
        rows.append(f"| {name} | " + " | ".join(cells) + " |")
    rows.append("| **total** | " + " | ".join(f"**{t:.1f}**" for t in b.totals().values()) + " |")
    rows.append(f"\nKV cache needed per engine: {b.kv_needed:.1f} GiB; capacity {b.capacity} GiB.")
    return "\n".join(rows)


DOCUMENTED = (
    ("grpo_7b", "grpo_7b (colocated, 8 learner ranks + 8 sleeping vLLM engines)", QWEN25_VL_7B),
    ("grpo_7b_split", "grpo_7b_split (4 learner GPUs + 4 vLLM GPUs)", QWEN25_VL_7B),
    ("grpo_3b", "grpo_3b (colocated)", QWEN25_VL_3B),
)


def main(argv: list[str] | None = None) -> int:
    from r2dist.recipes import load_config

    del argv
    for recipe, title, shape in DOCUMENTED:
        print(markdown(title, budget_for_config(load_config(recipe), shape)), end="\n\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
