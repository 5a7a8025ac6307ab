"""Self-supervised traversability cost from IMU z-acceleration (paper eq. 1) and its BEV labels.

Cost (metaverse.tex Sec. III-A, eq. 1)::

    c_t = sum_{n=0}^{j} |w_z(f_n, t)|^2 / r_n,   f_n = 2^n f_0,  f_0 = 0.16 Hz ... f_j = 5.12 Hz

* Wavelet: real Morlet, PyWavelets ``'morl'`` (``psi(x) = exp(-x^2/2) cos(5x)``, support [-8, 8],
  central frequency ``F_c = pywt.central_frequency('morl') = 0.8125`` cycles per unit).
* Scale to frequency: ``s_n = F_c / (f_n * dt)`` with ``dt = 1 / rate_hz`` the IMU sampling period
  in seconds (``pywt.frequency2scale('morl', f_n * dt)``); scales are in samples.
* Rectification ``r_n``: pywt's CWT normalises by ``sqrt(s)``, so a unit sine at its own scale has
  ``|w|^2 ~= 0.78 s`` (measured: ~820 at 0.16 Hz and ~25 at 5.12 Hz for 200 Hz sampling).
  ``rectification="scale"`` (default) divides by ``s_n`` as Liu et al. 2007 (the paper's cited
  rectification) do: a sine of amplitude A then costs ``~0.78 A^2`` per scale whatever its frequency
  or the sampling rate, so a 0.6 Hz undulation and a 2.5 Hz bump train of equal amplitude cost about
  the same. ``rectification="frequency"`` is the paper's literal text (divide by ``f_n`` in Hz); it
  weights low frequencies by ``s_n / f_n ~ 1 / f_n^2`` (a 0.6 Hz undulation ~14x over a 2.5 Hz bump
  train of equal amplitude) and grows linearly with the sampling rate.
* Edges: the signal is extended by symmetric (mirror) padding of ``ceil(8 s_max)`` samples (the
  wavelet's full support at the largest scale) on both sides, transformed with FFT convolution and
  cropped back. Mirroring avoids step artefacts, but within the cone of influence (about
  ``sqrt(2) s_n`` samples, i.e. ~1.4 / f_n s: ~9 s for f_0) of either end the low-frequency power is
  biased; collectors should drive a lead-in/lead-out, and the online helper's newest samples share
  this bias.
* Gravity: the static part of ``a_z`` (g cos(pitch)cos(roll) plus sensor bias) is removed by
  subtracting a centred moving mean over ``gravity_window_s`` (default 20 s, i.e. ~3 periods of f_0;
  the residual gain of this high-pass at 0.16 Hz is 1 - sinc(3.2) ~= 1.06). The Morlet's
  near-zero mean removes what is left.

Labels (Sec. III-A, "assigned to BEV grids along the positions of the trajectory"): every cost sample
is attached to the ground under the four wheel contact patches at its time, giving world-frame
labelled ground points. A LiDAR frame's labels are those points (over a chosen time span) expressed
in the frame's vehicle coordinates, rasterised to the grid (mean per cell + mask) only after
augmentation, so augmentation moves labels with the points by construction. The BEV projection uses
the planar pose (x, y, yaw); roll and pitch are ignored.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
import pywt
from scipy.ndimage import uniform_filter1d

from .grid import BevGrid

_WAVELET = "morl"
_SUPPORT = 8.0  # half-support of 'morl' in units of the scale


@dataclass(frozen=True)
class CostConfig:
    """Wavelet cost parameters (eq. 1)."""

    f0: float = 0.16  # Hz, lowest frequency scale f_0
    n_scales: int = 6  # j + 1 scales, f_n = 2^n f0 (0.16 ... 5.12 Hz)
    rectification: str = "scale"  # "scale" (Liu et al. 2007) or "frequency" (paper's literal text)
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
        return pywt.frequency2scale(_WAVELET, self.frequencies / rate_hz)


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
    """``a_z`` [m/s^2] minus its centred moving mean over ``window_s`` seconds (mirror edges)."""
    n = max(1, int(round(window_s * rate_hz)))
    return a_z - uniform_filter1d(a_z, size=min(n, 2 * a_z.size - 1), mode="reflect")


def wavelet_power(a_z: np.ndarray, rate_hz: float, cfg: CostConfig = CostConfig()) -> np.ndarray:
    """Unrectified Morlet power ``|w_z(f_n, t)|^2``, shape ``(n_scales, T)``.

    ``a_z``: z specific force or acceleration in m/s^2 sampled uniformly at ``rate_hz`` (>= 100 Hz).
    Gravity is removed first (see module docstring). Raises ValueError on non-finite input.
    """
    a = _check_signal(a_z, rate_hz, cfg)
    a = remove_gravity(a, rate_hz, cfg.gravity_window_s)
    scales = cfg.scales(rate_hz)
    pad = int(math.ceil(_SUPPORT * scales.max()))
    padded = np.pad(a, pad, mode="symmetric")
    coef, _ = pywt.cwt(padded, scales, _WAVELET, sampling_period=1.0 / rate_hz, method="fft")
    return np.abs(coef[:, pad : pad + a.size]) ** 2


def traversability_cost(
    a_z: np.ndarray, rate_hz: float, cfg: CostConfig = CostConfig()
) -> np.ndarray:
    """Per-sample cost ``c_t`` of eq. 1, shape ``(T,)`` float64 (rectification per ``cfg``)."""
    power = wavelet_power(a_z, rate_hz, cfg)
    if cfg.rectification == "scale":
        r = cfg.scales(rate_hz)
    else:
        r = cfg.frequencies
    return (power / r[:, None]).sum(axis=0)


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
    imu = np.asarray(imu, dtype=np.float64)
    if imu.ndim != 2 or imu.shape[1] != 7:
        raise ValueError(f"imu must have shape (T, 7), got {imu.shape}")
    if not np.all(np.isfinite(imu)):
        raise ValueError("imu contains non-finite values")
    rate = imu_rate(imu[:, 0])
    return imu[:, 0].copy(), traversability_cost(imu[:, 3], rate, cfg)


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
        self._rows: deque[np.ndarray] = deque(maxlen=max(2, int(round(buffer_s * rate_hz))))

    def push(self, rows: np.ndarray) -> None:
        rows = np.atleast_2d(np.asarray(rows, dtype=np.float64))
        if rows.shape[1] != 7 or not np.all(np.isfinite(rows)):
            raise ValueError(f"IMU rows must be finite with shape (n, 7), got {rows.shape}")
        last = self._rows[-1][0] if self._rows else -np.inf
        if np.any(np.diff(np.concatenate([[last], rows[:, 0]])) <= 0):
            raise ValueError("IMU times must be strictly increasing across pushes")
        self._rows.extend(rows)

    def recent(self, window_s: float, settle_s: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        if len(self._rows) < 2:
            return np.empty(0), np.empty(0)
        buf = np.asarray(self._rows)
        c = traversability_cost(buf[:, 3], self.rate_hz, self.cfg)
        t_end = buf[-1, 0] - settle_s
        keep = (buf[:, 0] > t_end - window_s) & (buf[:, 0] <= t_end)
        return buf[keep, 0], c[keep]


# ----------------------------------------------------------------------------- projection


@dataclass(frozen=True)
class VehicleGeometry:
    """Wheel layout; the vehicle reference point is midway between the axles (docs/INTERFACES.md)."""

    wheelbase: float = 2.9  # m, front-to-rear axle distance
    track: float = 1.65  # m, left-to-right wheel centre distance
    patch_length: float = 0.3  # m, contact patch extent along x
    patch_width: float = 0.25  # m, contact patch extent along y
    patch_step: float = 0.15  # m, spacing of the points sampling a patch (<= grid cell)

    def __post_init__(self) -> None:
        for name in ("wheelbase", "track", "patch_step"):
            if not getattr(self, name) > 0:
                raise ValueError(f"VehicleGeometry.{name} must be > 0, got {getattr(self, name)}")
        for name in ("patch_length", "patch_width"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"VehicleGeometry.{name} must be >= 0, got {getattr(self, name)}")

    def patch_offsets(self) -> np.ndarray:
        """Vehicle-frame points ``(P, 2)`` [m] sampling the four contact patches."""

        def axis(extent: float) -> np.ndarray:
            n = int(math.ceil(extent / self.patch_step)) + 1 if extent > 0 else 1
            return np.linspace(-extent / 2, extent / 2, n)

        dx, dy = np.meshgrid(axis(self.patch_length), axis(self.patch_width), indexing="ij")
        local = np.stack([dx.ravel(), dy.ravel()], axis=1)
        wheels = np.array(
            [[sx * self.wheelbase / 2, sy * self.track / 2] for sx in (1, -1) for sy in (1, -1)]
        )
        return (wheels[:, None, :] + local[None, :, :]).reshape(-1, 2)


@dataclass(frozen=True)
class LabelConfig:
    """How cost samples become labelled ground points."""

    label_rate_hz: float = 50.0  # Hz, cost samples are block-averaged to this rate before projection
    past_s: float = 2.0  # s, default per-frame label span before the frame time
    future_s: float = 12.0  # s, default per-frame label span after the frame time

    def __post_init__(self) -> None:
        if not self.label_rate_hz > 0:
            raise ValueError(f"LabelConfig.label_rate_hz must be > 0, got {self.label_rate_hz}")
        for name in ("past_s", "future_s"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"LabelConfig.{name} must be >= 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class LabelPoints:
    """World-frame labelled ground points of an episode, sorted by time."""

    xy: np.ndarray  # (L, 2) float64, world m
    cost: np.ndarray  # (L,) float32, eq. 1
    t: np.ndarray  # (L,) float64, s, time the wheel was there
    speed: np.ndarray  # (L,) float32, m/s, vehicle speed at that time

    def span(self, t0: float, t1: float) -> slice:
        """Index range of points with ``t0 <= t <= t1``."""
        return slice(int(np.searchsorted(self.t, t0, "left")), int(np.searchsorted(self.t, t1, "right")))


def interpolate_planar(traj_t: np.ndarray, traj_pose: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Planar poses ``(n, 3)`` [x, y, yaw] at times ``t`` from a ``(S, 6)`` pose trajectory."""
    yaw = np.unwrap(traj_pose[:, 5])
    return np.stack(
        [np.interp(t, traj_t, traj_pose[:, 0]), np.interp(t, traj_t, traj_pose[:, 1]), np.interp(t, traj_t, yaw)],
        axis=1,
    )


def make_label_points(
    traj_t: np.ndarray,
    traj_pose: np.ndarray,
    cost_t: np.ndarray,
    cost: np.ndarray,
    vehicle: VehicleGeometry = VehicleGeometry(),
    cfg: LabelConfig = LabelConfig(),
) -> LabelPoints:
    """Attach cost samples to the wheel contact patches along the trajectory (world frame).

    ``traj_t (S,)`` s and ``traj_pose (S, 6)`` world poses; ``cost_t (T,)``, ``cost (T,)`` from
    :func:`cost_from_imu`. Samples outside the trajectory's time span are dropped.
    """
    traj_t, traj_pose = np.asarray(traj_t, np.float64), np.asarray(traj_pose, np.float64)
    cost_t, cost = np.asarray(cost_t, np.float64), np.asarray(cost, np.float64)
    for name, arr in (("traj_t", traj_t), ("traj_pose", traj_pose), ("cost_t", cost_t), ("cost", cost)):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} contains non-finite values")
    if traj_pose.shape != (traj_t.size, 6) or traj_t.size < 2 or np.any(np.diff(traj_t) <= 0):
        raise ValueError("trajectory needs >= 2 strictly increasing times and (S, 6) poses")
    keep = (cost_t >= traj_t[0]) & (cost_t <= traj_t[-1])
    cost_t, cost = cost_t[keep], cost[keep]
    if cost_t.size == 0:
        return LabelPoints(np.empty((0, 2)), np.empty(0, np.float32), np.empty(0), np.empty(0, np.float32))
    b = np.floor((cost_t - cost_t[0]) * cfg.label_rate_hz).astype(np.int64)
    n = np.bincount(b)
    nz = n > 0
    tb = (np.bincount(b, weights=cost_t)[nz] / n[nz])
    cb = (np.bincount(b, weights=cost)[nz] / n[nz])
    pose = interpolate_planar(traj_t, traj_pose, tb)
    vxy = np.gradient(traj_pose[:, :2], traj_t, axis=0)
    speed = np.interp(tb, traj_t, np.hypot(vxy[:, 0], vxy[:, 1]))
    off = vehicle.patch_offsets()
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    wx = pose[:, None, 0] + c[:, None] * off[None, :, 0] - s[:, None] * off[None, :, 1]
    wy = pose[:, None, 1] + s[:, None] * off[None, :, 0] + c[:, None] * off[None, :, 1]
    p = off.shape[0]
    return LabelPoints(
        xy=np.stack([wx.ravel(), wy.ravel()], axis=1),
        cost=np.repeat(cb, p).astype(np.float32),
        t=np.repeat(tb, p),
        speed=np.repeat(speed, p).astype(np.float32),
    )


def world_to_vehicle(xy: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """World points ``(n, 2)`` into the vehicle frame of ``pose`` [x, y, z, roll, pitch, yaw]."""
    c, s = math.cos(pose[5]), math.sin(pose[5])
    d = xy - np.asarray(pose[:2])[None, :]
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)


def frame_label_points(labels: LabelPoints, pose: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """Labelled ground points driven over in ``[t0, t1]``, in ``pose``'s vehicle frame: ``(M, 3)``
    float32 ``[x, y, cost]``."""
    sl = labels.span(t0, t1)
    out = np.empty((sl.stop - sl.start, 3), np.float32)
    out[:, :2] = world_to_vehicle(labels.xy[sl], pose)
    out[:, 2] = labels.cost[sl]
    return out


def rasterise_labels(points: np.ndarray, grid: BevGrid) -> tuple[np.ndarray, np.ndarray]:
    """Mean label cost per cell: ``(cost (H, W) float32, mask (H, W) bool)``; unlabelled cells 0."""
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] < 3:
        raise ValueError(f"label points must have shape (M, 3), got {points.shape}")
    if not np.all(np.isfinite(points[:, :3])):
        raise ValueError("label points contain non-finite values")
    i, j, valid = grid.cell_index(points)
    flat = (i * grid.W + j)[valid]
    n = np.bincount(flat, minlength=grid.H * grid.W)
    s = np.bincount(flat, weights=points[valid, 2], minlength=grid.H * grid.W)
    mask = n > 0
    cost = np.zeros(grid.H * grid.W, np.float32)
    cost[mask] = s[mask] / n[mask]
    return cost.reshape(grid.shape), mask.reshape(grid.shape)
