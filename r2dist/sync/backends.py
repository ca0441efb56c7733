"""Which transfer backend a layout uses (one rule, read by the runtime and the docs)."""

from __future__ import annotations

from r2dist.config import Config

ENGINES = ("hf", "vllm")
# colocated -> backend. vLLM's own transfers need CUDA; r2dist's run on CPU, for the HF
# engine and for vLLM's CPU build (registered with vLLM by ``sync.vllm_plugin``).
GPU_BACKENDS = {False: "nccl", True: "ipc"}  # vLLM's NCCL broadcast, CUDA IPC handles
CPU_BACKENDS = {False: "broadcast", True: "shm"}  # gloo broadcast, shared-memory handles
HANDLE_BACKENDS = ("shm", "ipc")  # learner rank i hands its copy to the engine on its device


def vllm_on_gpu(cfg: Config) -> bool:
    """vLLM engines on GPUs: a layout that gives rollout workers GPUs, outside a rehearsal
    (whose GPUs are logical Ray resources of a CPU machine)."""
    return cfg.rollout.engine == "vllm" and cfg.ray.num_gpus_per_rollout > 0 and not cfg.rehearsal


def transfer_backend(cfg: Config) -> str:
    """The backend for ``cfg``'s engine and placement."""
    table = GPU_BACKENDS if vllm_on_gpu(cfg) else CPU_BACKENDS
    return table[bool(cfg.ray.colocate)]


def uses_handles(backend: str) -> bool:
    """Handle backends: learner rank i hands its copy to the engine on its device."""
    return backend in HANDLE_BACKENDS
