"""Self-supervised traversability cost from IMU z-acceleration (paper eq. 1).

Cost (metaverse.tex Sec. III-A, eq. 1)::

    c_t = sum_{n=0}^{j} |w_z(f_n, t)|^2 / r_n,   f_n = 2^n f_0,  f_0 = 0.16 Hz ... f_j = 5.12 Hz

* Wavelet (``CostConfig.wavelet``): by default PyWavelets' complex Morlet ``'cmor0.5-1.0'``
  (``psi(x) = (pi B)^-1/2 exp(-x^2 / B) exp(2 pi i C x)``, B = 0.5, C = 1.0 cycle per unit). Being
  analytic, its ``|w|^2`` is the phase-free wavelet power spectrum of Torrence & Compo (1998), the
  quantity Liu et al. (2007) rectify: a steady sine costs the same at every instant. The real
  Morlet ``'morl'`` (``exp(-x^2/2) cos(5x)``) is kept as an option; its ``|w|^2`` swings between
  zero and twice the band's power at twice the vibration's frequency (phase noise no map can
  predict). B = 0.5 is the shortest envelope of the family (a std of half a period): the summed
  response to a sine stays within 0.57-1.0 of its maximum between 0.25 and 4.5 Hz, where
  ``'cmor1.5-1.0'`` dips to 0.07 between the octaves and ``'morl'`` to 0.12 (measured).
* Scale to frequency: ``s_n = C / (f_n * dt)`` samples with ``dt = 1 / rate_hz``
  (``pywt.frequency2scale``).
* Rectification ``r_n`` (``CostConfig.rectification``): pywt's CWT normalises by ``sqrt(s)``, so a
  sine of amplitude A at its own scale has ``|w|^2 = g A^2 s`` with a gain ``g`` of the wavelet
  (measured once per wavelet on a unit sine by :func:`unit_sine_gain`: ~0.25 for the complex Morlets,
  ~0.39 time-averaged for ``'morl'``). ``"scale"`` (default) divides by ``g s_n``, the scale
  rectification of Liu et al. (2007) made exact: a unit sine at ``f_n`` costs 1.0 at scale n, at
  any n and any sampling rate. ``"frequency"`` is the paper's literal text (divide by ``f_n`` in
  Hz); it weights low frequencies by ``~1 / f_n^2`` and grows with the sampling rate.
* Edges: the signal is extended by symmetric (mirror) padding of the wavelet's effective support at
  the largest scale on both sides, transformed with FFT convolution and cropped back. Within the cone
  of influence (about ``sqrt(2) s_n`` samples, i.e. ~1.4 / f_n s) of either end the low-frequency
  power is biased; collectors drive a lead-in/lead-out, and the online helper's newest samples share
  this bias.
* Gravity: the static part of ``a_z`` (g cos(pitch)cos(roll) plus sensor bias) is removed by
  subtracting a Gaussian low-pass of the signal (std ``gravity_window_s / 4``, 5 s by default), whose
  gain at f_0 is 3e-6 (:func:`remove_gravity`).

The projection of costs onto the ground (wheel patches, axle attribution, rasterisation) is in
:mod:`traversability.projection`; its names are re-exported here.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import pywt

from .wavelet_transform import cwt, cwt_tail, gaussian_lowpass

WAVELETS: tuple[str, ...] = ("cmor0.5-1.0", "cmor1.0-1.0", "cmor1.5-1.0", "morl")
"""Wavelets :class:`CostConfig` accepts (the complex Morlets are phase-free)."""
_SUPPORT = {"morl": 8.0, "cmor0.5-1.0": 3.0, "cmor1.0-1.0": 4.0, "cmor1.5-1.0": 5.0}
"""Half-support [units of the scale] beyond which each wavelet's envelope is below 1e-6."""
_DIRECT_COLUMNS = 64
"""Up to this many columns :func:`wavelet_power_tail` sums directly (cheaper than a whole transform)."""


@dataclass(frozen=True)
class CostConfig:
    """Wavelet cost parameters (eq. 1)."""

    f0: float = 0.16  # Hz, lowest frequency scale f_0
    n_scales: int = 6  # j + 1 scales, f_n = 2^n f0 (0.16 ... 5.12 Hz)
    rectification: str = "scale"  # "scale" (Liu et al. 2007: unit sine costs 1 per scale) or "frequency"
    wavelet: str = "cmor0.5-1.0"  # one of WAVELETS; "morl" is the real Morlet of earlier datasets
    gravity_window_s: float = 20.0  # s, moving-mean window for the static part of a_z
    min_rate_hz: float = 100.0  # Hz, lowest accepted IMU rate

    def __post_init__(self) -> None:
        if not (math.isfinite(self.f0) and self.f0 > 0):
            raise ValueError(f"CostConfig.f0 must be > 0, got {self.f0}")
        if self.n_scales < 1:
            raise ValueError(f"CostConfig.n_scales must be >= 1, got {self.n_scales}")
        if self.rectification not in ("scale", "frequency"):
            raise ValueError(
                f"CostConfig.rectification must be 'scale' or 'frequency', got {self.rectification!r}"
            )
        if self.wavelet not in WAVELETS:
            raise ValueError(f"CostConfig.wavelet must be one of {WAVELETS}, got {self.wavelet!r}")
        if not (self.gravity_window_s > 0):
            raise ValueError(f"CostConfig.gravity_window_s must be > 0, got {self.gravity_window_s}")
        if not (self.min_rate_hz > 0):
            raise ValueError(f"CostConfig.min_rate_hz must be > 0, got {self.min_rate_hz}")

    @property
    def frequencies(self) -> np.ndarray:
        """f_n in Hz, shape (n_scales,)."""
        return self.f0 * 2.0 ** np.arange(self.n_scales)

    def scales(self, rate_hz: float) -> np.ndarray:
        """CWT scales (samples) of f_n at ``rate_hz``: ``s_n = F_c rate_hz / f_n``."""
        return np.array(_scales(self.wavelet, float(self.f0), int(self.n_scales), float(rate_hz)))

    def rectifier(self, rate_hz: float) -> np.ndarray:
        """``r_n`` of eq. 1, shape ``(n_scales,)``: ``g s_n`` ("scale") or ``f_n`` ("frequency")."""
        if self.rectification == "scale":
            return unit_sine_gain(self.wavelet) * self.scales(rate_hz)
        return self.frequencies


@lru_cache(maxsize=64)
def _scales(wavelet: str, f0: float, n_scales: int, rate_hz: float) -> tuple[float, ...]:
    # pywt.frequency2scale evaluates the wavelet to find its centre frequency (~0.7 ms a call)
    return tuple(float(s) for s in pywt.frequency2scale(wavelet, f0 * 2.0 ** np.arange(n_scales) / rate_hz))


@lru_cache(maxsize=None)
def unit_sine_gain(wavelet: str) -> float:
    """``g`` with ``|w|^2 = g A^2 s`` for a sine of amplitude A at the wavelet's own scale s (time
    mean over the signal's middle), measured on a 1 Hz unit sine at 100 Hz (scale 100 / F_c)."""
    rate, f = 100.0, 1.0
    t = np.arange(int(40 * rate)) / rate
    scale = pywt.frequency2scale(wavelet, np.array([f / rate]))
    pad = int(math.ceil(_SUPPORT[wavelet] * scale[0]))
    coef, _ = pywt.cwt(np.pad(np.sin(2 * np.pi * f * t), pad, mode="symmetric"), scale, wavelet,
                       sampling_period=1.0 / rate, method="fft")
    power = np.abs(coef[0, pad : pad + t.size]) ** 2
    return float(power[t.size // 4 : 3 * t.size // 4].mean() / scale[0])


def _check_signal(a_z: np.ndarray, rate_hz: float, cfg: CostConfig) -> np.ndarray:
    a = np.asarray(a_z, dtype=np.float64)
    if a.ndim != 1 or a.size < 2:
        raise ValueError(f"a_z must be a 1-D array of >= 2 samples, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"a_z contains {int(np.sum(~np.isfinite(a)))} non-finite samples")
    if not (math.isfinite(rate_hz) and rate_hz >= cfg.min_rate_hz):
        raise ValueError(f"rate_hz must be >= {cfg.min_rate_hz} Hz, got {rate_hz}")
    if cfg.frequencies[-1] >= rate_hz / 2:
        raise ValueError(f"f_j = {cfg.frequencies[-1]} Hz is above Nyquist of {rate_hz} Hz")
    return a


def remove_gravity(a_z: np.ndarray, rate_hz: float, window_s: float) -> np.ndarray:
    """``a_z`` [m/s^2] minus its Gaussian-smoothed self (std ``window_s / 4`` seconds, mirror edges).

    The Gaussian's gain is ``exp(-2 pi^2 sigma^2 f^2)``: 3e-6 at f_0 = 0.16 Hz for the default 20 s
    window (sigma 5 s), so the band's power is untouched, while the static part (and anything slower
    than ~0.04 Hz, the half-power point) goes. A moving mean of the same length would leave side lobes
    that lift or damp the lowest scales by 5-12 %."""
    sigma = window_s * rate_hz / 4.0
    return a_z - gaussian_lowpass(a_z, sigma, truncate=min(4.0, (a_z.size - 1) / max(sigma, 1e-9)))


def wavelet_power(a_z: np.ndarray, rate_hz: float, cfg: CostConfig = CostConfig()) -> np.ndarray:
    """Unrectified Morlet power ``|w_z(f_n, t)|^2``, shape ``(n_scales, T)``.

    ``a_z``: z specific force or acceleration in m/s^2 sampled uniformly at ``rate_hz`` (>= 100 Hz).
    Gravity is removed first (see module docstring). Raises ValueError on non-finite input.
    """
    return wavelet_power_tail(a_z, rate_hz, cfg, None)


def wavelet_power_tail(a_z: np.ndarray, rate_hz: float, cfg: CostConfig = CostConfig(), n: int | None = None,
                       end: int | None = None) -> np.ndarray:
    """Columns ``[end - n, end)`` of :func:`wavelet_power` (``end`` defaults to ``T``; ``n = None``:
    all ``T``), shape ``(n_scales, n)``. A few columns are summed directly over the wavelet
    (:func:`~traversability.wavelet_transform.cwt_tail`) instead of transforming the whole signal:
    what a streaming cost needs each control period; the values are the same to rounding."""
    a = _check_signal(a_z, rate_hz, cfg)
    end = a.size if end is None else int(end)
    if not (1 <= end <= a.size and (n is None or 1 <= n <= end)):
        raise ValueError(f"wavelet_power_tail: need 1 <= n <= end <= {a.size} samples, got n={n}, end={end}")
    a = remove_gravity(a, rate_hz, cfg.gravity_window_s)
    scales = cfg.scales(rate_hz)
    pad = int(math.ceil(_SUPPORT[cfg.wavelet] * scales.max()))
    padded = np.pad(a, pad, mode="symmetric")
    if n is None or n > _DIRECT_COLUMNS:
        coef = cwt(padded, scales, cfg.wavelet)[:, pad : pad + end]
        return np.abs(coef if n is None else coef[:, end - n:]) ** 2
    return np.abs(cwt_tail(padded, scales, cfg.wavelet, n, end=pad + end)) ** 2


def traversability_cost(
    a_z: np.ndarray, rate_hz: float, cfg: CostConfig = CostConfig()
) -> np.ndarray:
    """Per-sample cost ``c_t`` of eq. 1, shape ``(T,)`` float64 (rectification per ``cfg``)."""
    return traversability_cost_tail(a_z, rate_hz, cfg, None)


def traversability_cost_tail(a_z: np.ndarray, rate_hz: float, cfg: CostConfig = CostConfig(),
                             n: int | None = None, end: int | None = None) -> np.ndarray:
    """Samples ``[end - n, end)`` of :func:`traversability_cost` (see :func:`wavelet_power_tail`)."""
    power = wavelet_power_tail(a_z, rate_hz, cfg, n, end)
    return (power / cfg.rectifier(rate_hz)[:, None]).sum(axis=0)


def imu_rate(t: np.ndarray, tol: float = 0.01) -> float:
    """Sampling rate [Hz] of uniformly spaced, strictly increasing times ``t`` [s]."""
    t = np.asarray(t, dtype=np.float64)
    if t.ndim != 1 or t.size < 2 or not np.all(np.isfinite(t)):
        raise ValueError("IMU times must be a finite 1-D array of >= 2 samples")
    dt = np.diff(t)
    if np.any(dt <= 0):
        raise ValueError("IMU times must be strictly increasing")
    med = float(np.median(dt))
    if np.max(np.abs(dt - med)) > tol * med:
        raise ValueError(f"IMU times are not uniform within {tol:.0%}; resample first")
    # rounded to 1 uHz: pywt's wavelet discretisation jumps with tiny scale changes
    return float(round(1.0 / med, 6))


def cost_from_imu(imu: np.ndarray, cfg: CostConfig = CostConfig()) -> tuple[np.ndarray, np.ndarray]:
    """Cost of an IMU stream ``(T, 7)`` rows ``[t, fx, fy, fz, wx, wy, wz]`` -> ``(t (T,), c (T,))``."""
    imu = _checked_imu(imu)
    rate = imu_rate(imu[:, 0])
    return imu[:, 0].copy(), traversability_cost(imu[:, 3], rate, cfg)


def wheel_specific_force(imu: np.ndarray, wheelbase: float, track: float) -> np.ndarray:
    """z specific force [m/s^2] at the chassis points above the four wheels, shape ``(4, T)`` in the
    order front-left, front-right, rear-left, rear-right, from IMU rows ``(T, 7)``
    ``[t, fx, fy, fz, wx, wy, wz]`` taken at the vehicle reference point (mid-wheelbase; body axes x
    forward, y left, z up).

    Rigid-body transfer: a point at ``r = (x, y, 0)`` feels ``f + alpha x r + omega x (omega x r)``,
    whose z component is ``fz + alpha_x y - alpha_y x + omega_z (omega_x x + omega_y y)``, with the
    angular acceleration ``alpha = d omega / dt`` differenced from the gyro (a constant gyro bias drops
    out; its white noise lies mostly above the eq. 1 band). The IMU alone thus tells a left-wheel
    impact (roll) and a front-wheel one (pitch) from the others."""
    imu = np.asarray(imu, dtype=np.float64)
    t, fz, w = imu[:, 0], imu[:, 3], imu[:, 4:7]
    alpha = np.gradient(w, t, axis=0)
    out = np.empty((4, t.size))
    for k, (x, y) in enumerate([(sx * wheelbase / 2, sy * track / 2) for sx in (1, -1) for sy in (1, -1)]):
        out[k] = fz + alpha[:, 0] * y - alpha[:, 1] * x + w[:, 2] * (w[:, 0] * x + w[:, 1] * y)
    return out


def wheel_costs_from_imu(imu: np.ndarray, wheelbase: float, track: float,
                         cfg: CostConfig = CostConfig()) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 1 of the z specific force above each wheel (:func:`wheel_specific_force`): ``(t (T,),
    c (4, T))``, rows front-left, front-right, rear-left, rear-right."""
    imu = _checked_imu(imu)
    if not (wheelbase > 0 and track > 0):
        raise ValueError(f"wheelbase and track must be > 0, got {wheelbase}, {track}")
    return imu[:, 0].copy(), _wheel_costs(imu, imu_rate(imu[:, 0]), wheelbase, track, cfg)


def _wheel_costs(imu: np.ndarray, rate_hz: float, wheelbase: float, track: float, cfg: CostConfig,
                 n: int | None = None, end: int | None = None) -> np.ndarray:
    """``(4, T)`` eq. 1 costs of the z specific force above the four wheels (samples ``[end - n, end)``
    of them with ``n``, as :func:`traversability_cost_tail`)."""
    return np.stack([traversability_cost_tail(f, rate_hz, cfg, n, end)
                     for f in wheel_specific_force(imu, wheelbase, track)])


def _checked_imu(imu: np.ndarray) -> np.ndarray:
    """IMU rows as float64 ``(T, 7)``; ValueError on another shape or non-finite values."""
    imu = np.asarray(imu, dtype=np.float64)
    if imu.ndim != 2 or imu.shape[1] != 7:
        raise ValueError(f"imu must have shape (T, 7), got {imu.shape}")
    if not np.all(np.isfinite(imu)):
        raise ValueError("imu contains non-finite values")
    return imu


class OnlineCost:
    """Streaming cost for deployment: keeps the last ``buffer_s`` seconds of IMU rows.

    ``push(rows)`` appends ``(n, 7)`` IMU rows; ``recent(window_s)`` returns ``(t, c)`` for the last
    ``window_s`` seconds, computed on the whole buffer (so the low scales see enough context). The
    newest ~1.4 / f_n seconds lie in the cone of influence of the buffer end (mirror-padded) and are
    biased; pass ``settle_s`` to drop them.
    """

    def __init__(self, rate_hz: float, cfg: CostConfig = CostConfig(), buffer_s: float = 60.0):
        if not buffer_s > 0:
            raise ValueError(f"buffer_s must be > 0, got {buffer_s}")
        self.rate_hz, self.cfg = float(rate_hz), cfg
        self._capacity = max(2, int(round(buffer_s * rate_hz)))
        self._rows = np.empty((0, 7))  # the newest rows, at most ``_capacity`` (one array: recent() reads it whole)

    def push(self, rows: np.ndarray) -> None:
        rows = np.atleast_2d(np.asarray(rows, dtype=np.float64))
        if rows.shape[1] != 7 or not np.all(np.isfinite(rows)):
            raise ValueError(f"IMU rows must be finite with shape (n, 7), got {rows.shape}")
        last = self._rows[-1, 0] if len(self._rows) else -np.inf
        if np.any(np.diff(np.concatenate([[last], rows[:, 0]])) <= 0):
            raise ValueError("IMU times must be strictly increasing across pushes")
        self._rows = np.concatenate([self._rows, rows])[-self._capacity:]

    def recent(self, window_s: float, settle_s: float = 0.0,
               wheels: tuple[float, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(t (n,), c)`` of the last ``window_s`` s ending ``settle_s`` s before the newest row;
        ``c (n,)`` at the IMU, or ``(4, n)`` above the wheels when ``wheels = (wheelbase, track)`` [m]
        (:func:`wheel_costs_from_imu`)."""
        if len(self._rows) < 2:
            return np.empty(0), np.empty((0,) if wheels is None else (4, 0))
        buf = self._rows
        t_end = buf[-1, 0] - settle_s
        keep = np.flatnonzero((buf[:, 0] > t_end - window_s) & (buf[:, 0] <= t_end))
        if keep.size == 0:
            return np.empty(0), np.empty((0,) if wheels is None else (4, 0))
        # times increase, so the kept rows are one run [lo, hi): only its columns are transformed
        lo, hi = int(keep[0]), int(keep[-1]) + 1
        if wheels is None:
            c = traversability_cost_tail(buf[:, 3], self.rate_hz, self.cfg, hi - lo, hi)
        else:
            c = _wheel_costs(buf, self.rate_hz, *wheels, self.cfg, hi - lo, hi)
        return buf[lo:hi, 0], c


# projection onto the ground, re-exported (it lives in traversability.projection)
from .projection import (  # noqa: E402,F401
    LabelConfig, LabelPoints, VehicleGeometry, frame_label_points, interpolate_planar, make_label_points,
    rasterise_labels, world_to_vehicle,
)
