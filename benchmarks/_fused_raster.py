"""Shared helper of the benchmark scripts: what the learned map's fused world raster holds over a
world body (the provider's rolling raster, read from outside the env)."""

from __future__ import annotations

import numpy as np

from offroad_env.costmaps.metaverse import MetaverseProvider


def footprint_radius(f, margin: float = 0.0) -> float:
    """Radius [m] of a circle over a feature's footprint (a cap's longer half-axis, a cylinder's
    radius) plus ``margin``."""
    return max(f.dims[0], f.dims[1] if f.kind == "cap" else f.dims[0]) + margin


def require_fused_raster(provider) -> None:
    """A TypeError naming the maps that have one, unless ``provider`` is a learned map (the
    benchmarks below read its fused raster: std, non-traversability, known cells)."""
    if not isinstance(provider, MetaverseProvider):
        raise TypeError(f"the benchmark reads a learned map's fused raster (std, non-traversability); a "
                        f"{type(provider).__name__} has none: use metaverse, metaverse_static, baseline or pointwise")


def raster_cell_centres(provider) -> tuple[np.ndarray, np.ndarray]:
    """World x, y [m] of every cell centre of a ``metaverse`` provider's raster, ``(g, g)`` each."""
    require_fused_raster(provider)
    g, res = provider._g, provider.spec.resolution
    a, b = np.meshgrid(np.arange(g), np.arange(g), indexing="ij")
    return (provider.origin[0] + a + 0.5) * res, (provider.origin[1] + b + 0.5) * res


def footprint_peak(provider, f, margin: float = 0.0, centres=None) -> float | None:
    """Highest fused non-traversability probability (as the map reads it) over the known raster cells whose centre lies
    within :func:`footprint_radius` of the feature (``None``: none of them known yet).
    ``centres``: :func:`raster_cell_centres` of this raster state, if already computed."""
    wx, wy = raster_cell_centres(provider) if centres is None else centres
    m = ((wx - f.x) ** 2 + (wy - f.y) ** 2 <= footprint_radius(f, margin) ** 2) & provider.known
    return float(provider.nontrav_layer()[m].max()) if m.any() else None
