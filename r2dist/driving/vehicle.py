"""The ego car's geometry and the physical limits every module reads (docs/method.md §5).

One home for the numbers: the reward's bicycle steering and the feasibility
checks use ``WHEELBASE``; the feasibility checks and the synthetic world's
vehicle model use ``MU``, ``G`` and ``DELTA_MAX``; the collision metric, the
CoT facts and the bird's-eye plots use the ego box of the sample's dataset.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

WHEELBASE = 2.588  # m, the nuScenes ego (Renault Zoe), rear axle to front axle
MU = 0.8  # tyre-road friction of dry asphalt
G = 9.81  # m/s^2
DELTA_MAX = 0.6  # rad (34 degrees): a passenger car's largest front-wheel angle

EGO_BOX_KEY = "ego_box"  # sample.meta[EGO_BOX_KEY] = [length, width], written by the dataset


class EgoBox(NamedTuple):
    """Length and width (metres) of the ego footprint, centred on the waypoint."""

    length: float
    width: float


# The nuScenes ego as the ST-P3 / UniAD / VAD collision protocol boxes it; also the box
# of a dataset that records none (datasets written before the box was recorded).
NUSCENES_EGO = EgoBox(4.084, 1.85)


def ego_box(meta: Mapping[str, Any]) -> EgoBox:
    """The ego box a sample's ``meta`` records, else ``NUSCENES_EGO``."""
    box = meta.get(EGO_BOX_KEY)
    if box is None:
        return NUSCENES_EGO
    if not (
        isinstance(box, Sequence)
        and len(box) == 2
        and all(isinstance(v, int | float) and v > 0 for v in box)
    ):
        raise ValueError(f"meta.{EGO_BOX_KEY}: expected [length, width] in metres, got {box!r}")
    return EgoBox(float(box[0]), float(box[1]))


def dataset_ego_box(metas: Sequence[Mapping[str, Any]]) -> EgoBox:
    """The one ego box of a set of samples; samples of two cars are an error."""
    boxes = {ego_box(m) for m in metas}
    if len(boxes) > 1:
        raise ValueError(f"samples record different ego boxes ({sorted(boxes)}); evaluate one car")
    return boxes.pop() if boxes else NUSCENES_EGO
