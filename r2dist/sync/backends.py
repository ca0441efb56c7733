"""Which transfer backend a layout uses (one rule, read by the runtime and the docs)."""

from __future__ import annotations

from r2dist.config import Config

# backend -> (engine, colocated) it serves
BACKENDS = {
    "broadcast": ("hf", False),  # gloo broadcast from learner rank 0
    "shm": ("hf", True),  # shared-memory handles: the CPU rehearsal of CUDA IPC
    "nccl": ("vllm", False),  # vLLM's NCCL weight transfer
    "ipc": ("vllm", True),  # vLLM's CUDA IPC weight transfer
}


def transfer_backend(cfg: Config) -> str:
    """The backend for ``cfg``'s engine and placement."""
    wanted = (cfg.rollout.engine, bool(cfg.ray.colocate))
    return next(name for name, serves in BACKENDS.items() if serves == wanted)


def uses_handles(backend: str) -> bool:
    """Handle backends: learner rank i hands its copy to the engine on its device."""
    return BACKENDS[backend][1]
