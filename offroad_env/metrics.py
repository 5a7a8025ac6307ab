"""Vehicle-motion statistics of the paper's navigation tables (Table III, "Quantitative results
for the navigation experiments", and the adaptation table's means).

Six quantities, each reported as the mean of absolute values and the max of absolute values
over a run, in Table III's column order:

    vertical velocity [m/s]        world-frame z velocity of the chassis
    vertical acceleration [m/s^2]  world-frame z acceleration (gravity removed, i.e. d v_z / dt)
    roll rate, pitch rate [rad/s]  body roll / pitch rates
    roll acc., pitch acc. [rad/s^2]

Roll and pitch accelerations are derived inside :class:`MotionStats` by backward finite
differences of the rates at the sample interval ``dt`` (``(w_k - w_{k-1}) / dt``) unless the
caller passes them; the first sample after construction or :meth:`MotionStats.reset` has no
difference, so the acceleration statistics count one sample fewer than the others.
"""
from __future__ import annotations

import math
from typing import Mapping

__all__ = ["STAT_NAMES", "STAT_UNITS", "MotionStats", "format_row", "format_header", "wilson_interval"]

STAT_NAMES: tuple[str, ...] = (
    "vertical_vel", "vertical_acc", "roll_rate", "pitch_rate", "roll_acc", "pitch_acc",
)
STAT_UNITS: dict[str, str] = {
    "vertical_vel": "m/s", "vertical_acc": "m/s^2", "roll_rate": "rad/s",
    "pitch_rate": "rad/s", "roll_acc": "rad/s^2", "pitch_acc": "rad/s^2",
}


class _Acc:
    """Running sum / count / max of absolute values for the six quantities."""

    def __init__(self) -> None:
        self.sum = dict.fromkeys(STAT_NAMES, 0.0)
        self.n = dict.fromkeys(STAT_NAMES, 0)
        self.max = dict.fromkeys(STAT_NAMES, 0.0)

    def add(self, key: str, value: float) -> None:
        a = abs(value)
        self.sum[key] += a
        self.n[key] += 1
        if a > self.max[key]:
            self.max[key] = a

    def summary(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for k in STAT_NAMES:
            n = self.n[k]
            out[f"{k}_mean"] = self.sum[k] / n if n else math.nan
            out[f"{k}_max"] = self.max[k] if n else math.nan
        out["n_samples"] = float(self.n["vertical_vel"])
        return out


class MotionStats:
    """Accumulator of the Table III motion statistics, fed one physics/IMU sample at a time.

    ``dt`` is the sample interval in seconds used for the roll/pitch finite differences.
    Summaries are dicts with keys ``"<name>_mean"`` and ``"<name>_max"`` for every name in
    :data:`STAT_NAMES` (NaN when no sample of that quantity was added) and ``"n_samples"``.
    """

    def __init__(self, dt: float) -> None:
        if not isinstance(dt, (int, float)) or not math.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt must be a finite number > 0 (seconds), got {dt!r}")
        self.dt = float(dt)
        self.reset()

    def reset(self) -> None:
        """Start a new run: clears the episode and step windows and the rate history."""
        self._episode = _Acc()
        self._step = _Acc()
        self._prev_rates: tuple[float, float] | None = None

    def start_run(self) -> None:
        """Begin another trial that pools into the same statistics (Table III is over all
        trials): keeps the sums, cuts the finite-difference history."""
        self._prev_rates = None

    def add(self, vertical_vel: float, vertical_acc: float, roll_rate: float, pitch_rate: float,
            roll_acc: float | None = None, pitch_acc: float | None = None) -> None:
        """Add one sample: world-z velocity [m/s] and acceleration [m/s^2], body roll and pitch
        rates [rad/s]; roll/pitch accelerations [rad/s^2] optional (both or neither), else
        finite-differenced from the previous sample's rates. Non-finite input raises ValueError.
        """
        vals = {"vertical_vel": vertical_vel, "vertical_acc": vertical_acc,
                "roll_rate": roll_rate, "pitch_rate": pitch_rate}
        if (roll_acc is None) != (pitch_acc is None):
            raise ValueError("pass both roll_acc and pitch_acc, or neither")
        if roll_acc is not None:
            vals["roll_acc"], vals["pitch_acc"] = roll_acc, pitch_acc
        clean: dict[str, float] = {}
        for k, v in vals.items():
            try:
                f = float(v)
            except (TypeError, ValueError) as e:
                raise ValueError(f"{k} must be a real number, got {v!r}") from e
            if not math.isfinite(f):
                raise ValueError(f"{k} must be finite, got {v!r}")
            clean[k] = f
        if roll_acc is None and self._prev_rates is not None:
            clean["roll_acc"] = (clean["roll_rate"] - self._prev_rates[0]) / self.dt
            clean["pitch_acc"] = (clean["pitch_rate"] - self._prev_rates[1]) / self.dt
        self._prev_rates = (clean["roll_rate"], clean["pitch_rate"])
        for k, f in clean.items():
            self._episode.add(k, f)
            self._step.add(k, f)

    def step_summary(self) -> dict[str, float]:
        """Statistics of the samples added since the previous call (or reset); starts a new window.

        The finite-difference history carries over, so accelerations stay continuous.
        """
        out = self._step.summary()
        self._step = _Acc()
        return out

    def episode_summary(self) -> dict[str, float]:
        """Statistics of every sample since construction or :meth:`reset`."""
        return self._episode.summary()

    @staticmethod
    def format_row(summary: Mapping[str, float], success_rate: float, name: str = "") -> str:
        """Paper-style row of ``summary`` (see module-level :func:`format_row`)."""
        return format_row(summary, success_rate, name)


def format_header() -> str:
    """Column header matching :func:`format_row` (Table III order)."""
    cols = ["Method", "Success"]
    for k in STAT_NAMES:
        cols += [f"{k} mean [{STAT_UNITS[k]}]", f"{k} max"]
    return " & ".join(cols) + r" \\"


def format_row(summary: Mapping[str, float], success_rate: float, name: str = "") -> str:
    """A paper-style LaTeX table row: ``name & success & VV mean & VV max & VA mean & ... \\\\``,
    success to 2 decimals and the statistics to 4, in Table III's column order."""
    sr = float(success_rate)
    if not math.isfinite(sr) or not 0.0 <= sr <= 1.0:
        raise ValueError(f"success_rate must be in [0, 1], got {success_rate!r}")
    cells = [name, f"{sr:.2f}"]
    for k in STAT_NAMES:
        for s in ("mean", "max"):
            key = f"{k}_{s}"
            if key not in summary:
                raise ValueError(f"summary lacks {key!r}")
            cells.append(f"{float(summary[key]):.4f}")
    return " & ".join(cells) + r" \\"


def wilson_interval(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a success rate ``k / n`` (95 % for ``z = 1.96``); NaNs for n = 0."""
    if n == 0:
        return math.nan, math.nan
    if not 0 <= k <= n:
        raise ValueError(f"wilson_interval: need 0 <= k <= n, got k={k}, n={n}")
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return max(0.0, c - h), min(1.0, c + h)
