"""The ``shm`` backend's buffers: files in shared memory, named by a handle.

The CPU stand-in for CUDA IPC in a colocated layout: learner rank i writes its
gathered copy of each bucket into its own file, and the engine that shares its
placement bundle maps that file and loads from it, no copy on the way. A handle
is ``[path, nbytes]``: plain data that travels through Ray like vLLM's IPC
handles travel through its RPC. (PyTorch's own shared-memory tensors pass file
descriptors over a socket, which only works between a parent and its
children; Ray actors are not.)
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

SHM_DIR = Path("/dev/shm") if Path("/dev/shm").is_dir() else Path("/tmp")


def buffer_path(token: str, key: int) -> Path:
    """The file of learner group ``token``'s rank on device ``key``."""
    return SHM_DIR / f"r2dist-{token}-{key}"


class SharedBuffer:
    """One learner rank's reusable bucket buffer (sized for the largest bucket)."""

    def __init__(self, path: Path, nbytes: int):
        self.path = path
        self.tensor = torch.from_file(str(path), shared=True, size=max(nbytes, 1), dtype=torch.uint8)

    def write(self, flat: torch.Tensor) -> list:
        """Copy a packed bucket in; returns its handle."""
        self.tensor[: flat.numel()].copy_(flat)
        return [str(self.path), flat.numel()]

    def close(self) -> None:
        self.path.unlink(missing_ok=True)


def open_handle(handle: list) -> torch.Tensor:
    """The uint8 bytes a handle names (a mapping of the sender's file, not a copy)."""
    path, nbytes = handle
    if not os.path.exists(path):
        raise FileNotFoundError(f"weight-sync buffer {path} is gone (did the learner rank exit?)")
    return torch.from_file(path, shared=True, size=nbytes, dtype=torch.uint8)
