"""r2dist's CPU weight transfers as vLLM weight-transfer engines (a vLLM plugin).

vLLM loads the ``vllm.general_plugins`` entry point of every installed package
in every process it starts (pyproject.toml names ``register`` below), so the
engine-core process of a ``vllm.LLM`` knows ``r2dist_broadcast`` and
``r2dist_shm`` and builds the one its ``weight_transfer_config`` names. The
learner side is unchanged (``sync.senders``): the same client calls, chunking
and versions run as with vLLM's own ``nccl`` and ``ipc`` on GPUs, across the
same process boundary; only the wire differs (gloo, shared-memory files).

Importing this module imports no vLLM: the engine classes live in
``sync.vllm_receivers`` and are registered by module path (loaded lazily).
"""

from __future__ import annotations

import contextlib

# r2dist CPU backend (sync.backends.CPU_BACKENDS) -> the vLLM engine that receives it
VLLM_CPU_BACKENDS = {"broadcast": "r2dist_broadcast", "shm": "r2dist_shm"}
_CLASSES = {"r2dist_broadcast": "BroadcastEngine", "r2dist_shm": "SharedMemoryEngine"}


def register() -> None:
    """Register the engines with vLLM's factory (idempotent: vLLM may call it twice)."""
    from vllm.distributed.weight_transfer.factory import WeightTransferEngineFactory

    for name, cls in _CLASSES.items():
        # ValueError: "already registered" (the factory has no other way to ask).
        with contextlib.suppress(ValueError):
            WeightTransferEngineFactory.register_engine(name, "r2dist.sync.vllm_receivers", cls)
