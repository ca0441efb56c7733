"""The official nuScenes scene splits, by scene name.

v1.0-mini: ``mini_train`` (8 scenes) and ``mini_val`` (2 scenes).
v1.0-trainval: the official ``val`` split is the 150 scenes below; ``train`` is
every other scene of v1.0-trainval (its 850 scenes are exactly the official 700
train + 150 val, so the complement is the official train list). The val list
is written as number ranges and checked against the devkit's published list
(150 names, tested); it is data, not code, so no devkit is needed.
"""

from __future__ import annotations

from collections.abc import Iterable

from r2dist.data.nuscenes.tables import NuScenesError

VERSIONS = ("v1.0-mini", "v1.0-trainval")
SPLITS = ("train", "val")

MINI_TRAIN = (
    "scene-0061",
    "scene-0553",
    "scene-0655",
    "scene-0757",
    "scene-0796",
    "scene-1077",
    "scene-1094",
    "scene-1100",
)
MINI_VAL = ("scene-0103", "scene-0916")

# Official v1.0-trainval val scenes as inclusive (first, last) scene-number ranges.
_VAL_RANGES = (
    (3, 3), (12, 18), (35, 36), (38, 39), (92, 110), (221, 221), (268, 278),
    (329, 332), (344, 346), (519, 524), (552, 565), (625, 627), (629, 630),
    (632, 638), (770, 771), (775, 775), (777, 778), (780, 784), (794, 800),
    (802, 802), (904, 917), (919, 931), (962, 963), (966, 969), (971, 972),
    (1059, 1073),
)  # fmt: skip


def _names(ranges: Iterable[tuple[int, int]]) -> tuple[str, ...]:
    return tuple(f"scene-{n:04d}" for lo, hi in ranges for n in range(lo, hi + 1))


TRAINVAL_VAL = _names(_VAL_RANGES)


def split_scene_names(version: str, split: str, all_scene_names: Iterable[str]) -> list[str]:
    """The scene names of ``split`` in ``version`` that the dataroot holds, sorted.

    ``all_scene_names``: the names in the dataroot's scene table (train of
    v1.0-trainval is their complement of the val list). Raises NuScenesError for
    an unknown version or split, or when the dataroot holds none of the split.
    """
    if version not in VERSIONS:
        raise NuScenesError(f"unknown version {version!r}; expected one of {', '.join(VERSIONS)}")
    if split not in SPLITS:
        raise NuScenesError(f"unknown split {split!r}; expected one of {', '.join(SPLITS)}")
    present = set(all_scene_names)
    if version == "v1.0-mini":
        wanted = set(MINI_TRAIN if split == "train" else MINI_VAL)
    elif split == "val":
        wanted = set(TRAINVAL_VAL)
    else:
        wanted = present - set(TRAINVAL_VAL)
    names = sorted(wanted & present)
    if not names:
        label = f"mini_{split}" if version == "v1.0-mini" else split
        raise NuScenesError(f"{version}: the scene table holds none of the {label} scenes")
    return names
