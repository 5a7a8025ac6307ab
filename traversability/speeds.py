"""One rule for the lists of speeds the per-speed maps use (the network's ``speeds``, the env's
``map_speeds``, the controller's ``map_speeds``): finite, >= 0 m/s, strictly increasing."""
from __future__ import annotations

import math
from typing import Iterable


def validated_speeds(name: str, value: Iterable[float], allow_single: bool = False) -> tuple[float, ...]:
    """``value`` as a tuple of floats [m/s], or ``ValueError`` naming ``name``: finite, >= 0,
    strictly increasing, and empty or at least two of them (one too with ``allow_single``:
    a map predicted at one extra speed is fine, interpolating between speeds needs two)."""
    try:
        speeds = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a sequence of speeds in m/s, got {value!r}") from None
    ok = all(math.isfinite(v) and v >= 0 for v in speeds) and list(speeds) == sorted(set(speeds))
    if not ok or (len(speeds) == 1 and not allow_single):
        need = "" if allow_single else "empty or >= 2 "
        raise ValueError(f"{name} must be {need}strictly increasing finite speeds >= 0 m/s, got {value!r}")
    return speeds
