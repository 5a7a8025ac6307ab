"""Names of the on-disk episode format (one HDF5 file per episode, docs/DATASET.md) that the
writer (:mod:`.episode_writer`), the reader (:mod:`.episode_reader`) and the evaluation share:
the format's name and version, the ground-truth body roles, the evaluation's terrain categories,
the per-episode metadata and the error a malformed file raises.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

from .labels import CostConfig, LabelConfig, VehicleGeometry

FORMAT_NAME = "offroad-metaverse-episode"
FORMAT_VERSION = 1
EVAL_CATEGORIES = ("unpaved", "grassland", "profiled_road", "rough")
FOOTPRINT_ROLES = ("bump", "vegetation", "obstacle", "puddle")  # ground-truth body roles (world/role)


class DatasetFormatError(ValueError):
    """A file that is not a complete episode of this format; the message starts with its path."""


@dataclass(frozen=True)
class EpisodeMeta:
    """Per-episode metadata stored as file attributes."""

    terrain_classes: tuple[str, ...]  # names indexed by the per-frame class id
    seed: int = 0  # seed the episode was generated with
    scene: str = ""  # scene / course name
    class_mix: dict[str, float] = field(default_factory=dict)  # terrain class -> fraction
    vehicle: dict[str, Any] = field(default_factory=dict)  # vehicle parameters (JSON-able)
    geometry: VehicleGeometry = VehicleGeometry()  # wheel layout used for the labels
    cost: CostConfig = CostConfig()
    labels: LabelConfig = LabelConfig()

    def __post_init__(self) -> None:
        if not self.terrain_classes or not all(isinstance(c, str) for c in self.terrain_classes):
            raise ValueError("EpisodeMeta.terrain_classes must be a non-empty sequence of str")
        object.__setattr__(self, "terrain_classes", tuple(self.terrain_classes))
        json.dumps(self.vehicle), json.dumps(self.class_mix)  # must be JSON-able
