"""The label normalisation: eq. 1 costs [label units] to the network's [0, 1] and back.

The paper: "each cost is normalized into [0, 1]". The eq. 1 cost is heavy-tailed (on our episodes
the top 5 % of samples carry 54-80 % of the variance), so a linear division lets a squared error be
decided by rare impacts. :class:`CostNormaliser` ``kind="log"`` (default for training) is the
monotone map

    u = clip( log(1 + c / c_ref) / log(1 + c_top / c_ref), 0, 1 )

with ``c_ref`` the median and ``c_top`` the 99.5th percentile of the training labels (fitted by
:func:`fit_normaliser`, stored in every checkpoint): linear below ``c_ref``, logarithmic above, 1
from ``c_top`` on. :meth:`CostNormaliser.inverse` maps predictions back to label units.
``kind="linear"`` is ``u = c / c_ref`` unclipped, the normalisation of checkpoints written before
this module (their ``label_scale``).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

KINDS = ("log", "linear")


@dataclass(frozen=True)
class CostNormaliser:
    kind: str = "log"  # "log" or "linear"
    c_ref: float = 1.0  # label units: the median training label ("log"), the divisor ("linear")
    c_top: float = 10.0  # label units: the cost that maps to 1 ("log" only)

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"CostNormaliser.kind must be one of {KINDS}, got {self.kind!r}")
        if not (math.isfinite(self.c_ref) and self.c_ref > 0):
            raise ValueError(f"CostNormaliser.c_ref must be finite and > 0, got {self.c_ref}")
        if self.kind == "log" and not (math.isfinite(self.c_top) and self.c_top > self.c_ref):
            raise ValueError(f"CostNormaliser.c_top must be finite and > c_ref ({self.c_ref}), got {self.c_top}")

    @property
    def _span(self) -> float:
        return math.log1p(self.c_top / self.c_ref)

    def forward(self, cost):
        """Label units -> normalised units (numpy arrays or torch tensors; same type out)."""
        if self.kind == "linear":
            return cost / self.c_ref
        mod = _module(cost)
        return mod.clip(mod.log1p(mod.clip(cost, 0, None) / self.c_ref) / self._span, 0, 1)

    def inverse(self, u):
        """Normalised units -> label units (the inverse of :meth:`forward` on [0, 1])."""
        if self.kind == "linear":
            return u * self.c_ref
        mod = _module(u)
        return self.c_ref * mod.expm1(mod.clip(u, 0, 1) * self._span)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "CostNormaliser":
        unknown = sorted(set(d) - {"kind", "c_ref", "c_top"})
        if unknown:
            raise ValueError(f"CostNormaliser: unknown fields {unknown}")
        return cls(**{k: (float(v) if k != "kind" else str(v)) for k, v in d.items()})

    @classmethod
    def linear(cls, scale: float) -> "CostNormaliser":
        return cls("linear", float(scale), float(scale) * 10.0)


def as_normaliser(norm: "CostNormaliser | float") -> CostNormaliser:
    """A :class:`CostNormaliser`, or a positive number read as the linear ``label_scale`` of old."""
    if isinstance(norm, CostNormaliser):
        return norm
    if isinstance(norm, bool) or not (isinstance(norm, (int, float)) and math.isfinite(norm) and norm > 0):
        raise ValueError(f"label normalisation must be a CostNormaliser or a number > 0, got {norm!r}")
    return CostNormaliser.linear(float(norm))


def _module(x):
    if isinstance(x, np.ndarray) or np.isscalar(x):
        return np
    import torch

    return torch


def fit_normaliser(costs: np.ndarray, kind: str = "log", top_quantile: float = 0.995) -> CostNormaliser:
    """Fit on training label costs [label units]: ``c_ref`` the median (``kind="log"``) or the
    95th percentile (``"linear"``, as the earlier ``label_scale``), ``c_top`` the ``top_quantile``."""
    c = np.asarray(costs, np.float64)
    c = c[np.isfinite(c)]
    if c.size == 0:
        raise ValueError("fit_normaliser: no finite label costs")
    if kind == "linear":
        return CostNormaliser.linear(max(float(np.quantile(c, 0.95)), 1e-6))
    ref = max(float(np.median(c)), 1e-6)
    top = max(float(np.quantile(c, top_quantile)), ref * 1.01)
    return CostNormaliser("log", ref, top)
