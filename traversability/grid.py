"""Bird's-eye-view grid geometry for traversability labels and cost maps.

The paper (metaverse.tex, Sec. IV-A) crops the cloud at x in (0, 51.2) m, y in (-25.6, 25.6) m and
uses 0.2 m pillars, i.e. a 256 x 256 grid (preset ``"paper"``). The ``"cpu"`` preset keeps the
extent at 0.4 m cells (128 x 128) for the 2-core development machine.

Cell convention (this module, the dataset and the label rasteriser):
    row ``i`` runs along vehicle x (forward), column ``j`` along vehicle y (left), both increasing
    with the coordinate:  ``i = floor((x - x_min) / res)``, ``j = floor((y - y_min) / res)``;
    cell ``(i, j)`` has centre ``(x_min + (i + 0.5) res, y_min + (j + 0.5) res)``.
So row 0 is the *nearest* row and column 0 the *rightmost* column. This differs from the env's
observation convention (docs/INTERFACES.md: row 0 farthest forward, column 0 farthest left,
vehicle-centred); the env converts when it builds ``cost_map``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class BevGrid:
    """Axis-aligned BEV grid in the vehicle frame (x forward, y left)."""

    x_min: float  # m, lower x edge (inclusive)
    x_max: float  # m, upper x edge (exclusive)
    y_min: float  # m, lower y edge (inclusive)
    y_max: float  # m, upper y edge (exclusive)
    resolution: float  # m per cell, square cells

    def __post_init__(self) -> None:
        for name in ("x_min", "x_max", "y_min", "y_max", "resolution"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"BevGrid.{name} must be finite, got {getattr(self, name)!r}")
        if self.resolution <= 0:
            raise ValueError(f"BevGrid.resolution must be > 0, got {self.resolution}")
        if self.x_max <= self.x_min:
            raise ValueError(f"BevGrid.x_max ({self.x_max}) must exceed x_min ({self.x_min})")
        if self.y_max <= self.y_min:
            raise ValueError(f"BevGrid.y_max ({self.y_max}) must exceed y_min ({self.y_min})")
        for name, span in (("x", self.x_max - self.x_min), ("y", self.y_max - self.y_min)):
            n = span / self.resolution
            if abs(n - round(n)) > 1e-6:
                raise ValueError(
                    f"BevGrid.resolution ({self.resolution}) must divide the {name} extent ({span})"
                )

    @property
    def H(self) -> int:
        """Number of rows (along x)."""
        return int(round((self.x_max - self.x_min) / self.resolution))

    @property
    def W(self) -> int:
        """Number of columns (along y)."""
        return int(round((self.y_max - self.y_min) / self.resolution))

    @property
    def shape(self) -> tuple[int, int]:
        return (self.H, self.W)

    def cell_index(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Map vehicle-frame points ``(N, >=2)`` [m] to ``(i, j, valid)``.

        ``i, j`` are int64 (clipped into range so they can index safely), ``valid`` is True where
        the point lies inside ``[x_min, x_max) x [y_min, y_max)``. Non-finite points are invalid.
        """
        xy = np.asarray(xy)
        if xy.ndim != 2 or xy.shape[1] < 2:
            raise ValueError(f"xy must have shape (N, >=2), got {xy.shape}")
        fi = np.floor((xy[:, 0] - self.x_min) / self.resolution)
        fj = np.floor((xy[:, 1] - self.y_min) / self.resolution)
        with np.errstate(invalid="ignore"):
            valid = (fi >= 0) & (fi < self.H) & (fj >= 0) & (fj < self.W)
        i = np.where(valid, fi, 0).astype(np.int64)
        j = np.where(valid, fj, 0).astype(np.int64)
        return i, j, valid

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """Centres ``(x (H,), y (W,))`` in metres."""
        x = self.x_min + (np.arange(self.H) + 0.5) * self.resolution
        y = self.y_min + (np.arange(self.W) + 0.5) * self.resolution
        return x, y


PRESETS: dict[str, BevGrid] = {
    "paper": BevGrid(0.0, 51.2, -25.6, 25.6, 0.2),  # 256 x 256, Sec. IV-A
    "cpu": BevGrid(0.0, 51.2, -25.6, 25.6, 0.4),  # 128 x 128
}


def grid_preset(name: str) -> BevGrid:
    """Return a named grid preset (``"paper"`` or ``"cpu"``)."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown grid preset {name!r}; choose from {sorted(PRESETS)}") from None
