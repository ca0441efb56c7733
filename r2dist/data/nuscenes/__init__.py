"""nuScenes -> r2dist dataset conversion, reading the JSON tables directly (no devkit)."""

from r2dist.data.nuscenes.convert import ConvertStats, convert, iter_samples, write_samples
from r2dist.data.nuscenes.splits import split_scene_names
from r2dist.data.nuscenes.tables import TABLE_NAMES, NuScenesError, NuScenesTables, load_tables

__all__ = [
    "TABLE_NAMES",
    "ConvertStats",
    "NuScenesError",
    "NuScenesTables",
    "convert",
    "iter_samples",
    "load_tables",
    "split_scene_names",
    "write_samples",
]
