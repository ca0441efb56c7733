"""Where workers live: in this process (local) or as Ray actors (ray)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from r2dist.config import Config


def make_runtime(cfg: Config, splits: Mapping[str, str | Path]):
    """The runtime the recipe names; Ray is imported only when asked for."""
    if cfg.runtime == "ray":
        from r2dist.runtime.ray_runtime import RayRuntime

        return RayRuntime(cfg, splits)
    from r2dist.runtime.local import LocalRuntime

    return LocalRuntime(cfg, splits)
