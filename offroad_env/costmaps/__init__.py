"""Traversability cost maps for the ``cost_map`` observation (docs/INTERFACES.md).

Importing this package registers the learned METAVerse map (``"metaverse"``, online-adapted,
and ``"metaverse_static"``; ``"baseline"``, the non-meta network: :mod:`.metaverse`), the rule-based baselines of the paper's Sec. IV-B,
``"elevation"`` (:mod:`.elevation`) and ``"slope"`` (:mod:`.slope`), and the privileged oracles
``"privileged"`` and ``"fast"`` (:mod:`.privileged`). Other modules add theirs with
:func:`register_provider`.
"""
from .base import (
    CostMap,
    CostMapContract,
    CostMapProvider,
    CostMapSpec,
    PendingMap,
    available_providers,
    cell_centres,
    decode,
    encode,
    make_provider,
    provider_per_speed,
    register_provider,
    saturated_mean_is_obstacle,
    world_to_cell,
)
from .elevation import ElevationCostConfig, ElevationProvider
from .elevation_grid import ElevationGrid, ElevationGridConfig, GridCostProvider
from .slope import SlopeCostConfig, SlopeProvider
from . import privileged  # noqa: F401  registers "privileged" and "fast"
from . import metaverse  # noqa: F401  registers "metaverse" and "metaverse_static" (torch loads lazily)

__all__ = [
    "CostMap", "CostMapContract", "CostMapProvider", "CostMapSpec", "PendingMap", "available_providers", "cell_centres", "decode",
    "encode", "make_provider", "provider_per_speed", "register_provider", "saturated_mean_is_obstacle", "world_to_cell", "ElevationCostConfig",
    "ElevationProvider", "ElevationGrid", "ElevationGridConfig", "GridCostProvider",
    "SlopeCostConfig", "SlopeProvider",
]
