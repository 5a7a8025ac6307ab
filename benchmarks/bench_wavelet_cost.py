"""The eq. 1 cost's time per call, against PyWavelets' and SciPy's own routines in the same process.

    .venv/bin/python benchmarks/bench_wavelet_cost.py [--repeats 30] [--cpu 1]

Rows, each on the buffers OffRoad-v0 keeps (200 Hz IMU):

- ``reward``: the reward's cost of the newest control period (20 samples) of a 12 s buffer,
  ``OnlineCost.recent`` as ``env.step`` calls it, against the reference: the whole buffer's
  eq. 1 by ``pywt.cwt(method="fft")`` after ``scipy.ndimage.gaussian_filter1d`` (the code before the
  kernels were kept), its newest 20 samples;
- ``labels``: the online adaptation's labels, the cost above the four wheels over its 30 s buffer
  (``OnlineCost.recent(..., wheels=...)``), against the same reference per wheel.

Each figure is the median of ``--repeats`` calls; the ratio is ours over the reference. The outputs
are checked equal to 1e-9 relative before timing.
"""
from __future__ import annotations

import argparse
import math

import numpy as np
import pywt
from scipy.ndimage import gaussian_filter1d

from _process import add_process_options, apply_process_options
from _timing import median_seconds

from traversability.labels import _SUPPORT, CostConfig, OnlineCost, wheel_specific_force

FS = 200.0
WHEELS = (2.9, 1.65)  # m, wheelbase and track


def reference_cost(a_z: np.ndarray, cfg: CostConfig) -> np.ndarray:
    """Eq. 1 of a whole signal with the library routines alone (gravity, padding, pywt.cwt)."""
    sigma = cfg.gravity_window_s * FS / 4.0
    a = a_z - gaussian_filter1d(a_z, sigma, mode="reflect", truncate=min(4.0, (a_z.size - 1) / sigma))
    scales = pywt.frequency2scale(cfg.wavelet, cfg.frequencies / FS)
    pad = int(math.ceil(_SUPPORT[cfg.wavelet] * scales.max()))
    coef, _ = pywt.cwt(np.pad(a, pad, mode="symmetric"), scales, cfg.wavelet, method="fft")
    power = np.abs(coef[:, pad:pad + a.size]) ** 2
    return (power / cfg.rectifier(FS)[:, None]).sum(axis=0)


def imu_rows(seconds: float, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, seconds, 1.0 / FS)
    imu = np.zeros((t.size, 7))
    imu[:, 0] = t
    imu[:, 3] = 9.81 + np.where((t % 2.5) < 0.15, 5.0, 0.0) + 0.3 * rng.normal(size=t.size)
    imu[:, 4:7] = 0.05 * rng.normal(size=(t.size, 3))
    return imu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=30)
    add_process_options(ap, "nothing here")
    args = ap.parse_args()
    apply_process_options(args)
    cfg = CostConfig()

    imu = imu_rows(12.0)
    reward = OnlineCost(FS, buffer_s=12.0)
    reward.push(imu)
    ours = lambda: reward.recent(20 / FS)[1]  # noqa: E731
    ref = lambda: reference_cost(imu[:, 3], cfg)[-20:]  # noqa: E731
    np.testing.assert_allclose(ours(), ref(), rtol=1e-9)
    rows = [("reward: newest 0.1 s of a 12 s buffer", median_seconds(ours, args.repeats), median_seconds(ref, args.repeats))]

    imu = imu_rows(30.0, seed=1)
    labels = OnlineCost(FS, buffer_s=30.0)
    labels.push(imu)
    ours = lambda: labels.recent(30.0, wheels=WHEELS)[1]  # noqa: E731
    ref = lambda: np.stack([reference_cost(f, cfg) for f in wheel_specific_force(imu, *WHEELS)])  # noqa: E731
    np.testing.assert_allclose(ours(), ref(), rtol=1e-9)
    rows.append(("labels: 4 wheels over a 30 s buffer", median_seconds(ours, args.repeats),
                 median_seconds(ref, args.repeats)))

    print("| call | ours ms | library routines ms (same run) | ratio |")
    print("|---|---|---|---|")
    for name, a, b in rows:
        print(f"| {name} | {a * 1e3:.2f} | {b * 1e3:.2f} | {a / b:.2f} |")


if __name__ == "__main__":
    main()
