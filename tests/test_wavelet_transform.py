"""The eq. 1 transform's kernels equal PyWavelets' and SciPy's, and the streaming cost equals the
batch one."""
import os
import subprocess
import sys

import numpy as np
import pytest
import pywt
from scipy.ndimage import gaussian_filter1d

from traversability.labels import (
    CostConfig, OnlineCost, traversability_cost, traversability_cost_tail, wavelet_power, wavelet_power_tail,
    wheel_costs_from_imu,
)
from traversability.wavelet_transform import cwt, cwt_tail, gaussian_lowpass, scale_kernels

FS = 200.0
EQ1_SCALES = np.array([1250.0, 625.0, 312.5, 156.25, 78.125, 39.0625])  # 0.16-5.12 Hz at 200 Hz


@pytest.mark.parametrize("wavelet", ["cmor0.5-1.0", "cmor1.5-1.0", "morl"])
@pytest.mark.parametrize("length", [37, 2400, 9900])
def test_cwt_and_its_tail_equal_pywt(wavelet: str, length: int) -> None:
    x = np.random.default_rng(length).normal(size=length)
    scales = np.append(EQ1_SCALES, 2.7)
    ref = pywt.cwt(x, scales, wavelet, method="fft")[0]
    tol = 1e-12 * np.abs(ref).max()
    np.testing.assert_allclose(cwt(x, scales, wavelet), ref, rtol=0, atol=tol)
    n = min(20, length)
    np.testing.assert_allclose(cwt_tail(x, scales, wavelet, n), ref[:, -n:], rtol=0, atol=tol)
    np.testing.assert_allclose(cwt_tail(x, scales, wavelet, 3, end=length - 5), ref[:, length - 8:length - 5],
                               rtol=0, atol=tol)


def test_cwt_of_a_batch_and_the_kernels_are_kept() -> None:
    x = np.random.default_rng(0).normal(size=(4, 600))
    ref = pywt.cwt(x, EQ1_SCALES[3:], "cmor0.5-1.0", method="fft")[0]
    np.testing.assert_allclose(cwt(x, EQ1_SCALES[3:], "cmor0.5-1.0"), ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    kernels = scale_kernels("cmor0.5-1.0", tuple(EQ1_SCALES))
    assert kernels is scale_kernels("cmor0.5-1.0", tuple(EQ1_SCALES))
    assert [k.size for k in kernels] == [int(16 * s) + 1 for s in EQ1_SCALES]  # the wavelet's [-8, 8] at each scale
    with pytest.raises(ValueError, match="written|read-only"):
        kernels[0][0] = 0.0


def test_bad_arguments_are_named() -> None:
    with pytest.raises(ValueError, match="n <= end"):
        cwt_tail(np.zeros(10), EQ1_SCALES, "cmor0.5-1.0", 11)
    with pytest.raises(ValueError, match="scales"):
        scale_kernels("cmor0.5-1.0", (0.0,))
    with pytest.raises(ValueError, match="sigma"):
        gaussian_lowpass(np.zeros(5), 0.0, 4.0)
    with pytest.raises(ValueError, match="wavelet_power_tail"):
        wavelet_power_tail(np.zeros(400), FS, CostConfig(), 5, end=401)


@pytest.mark.parametrize("n,sigma", [(3, 1000.0), (2400, 1000.0), (5000, 1000.0), (500, 3.0)])
def test_gaussian_lowpass_equals_scipy(n: int, sigma: float) -> None:
    x = 9.81 + np.random.default_rng(n).normal(size=n)
    truncate = min(4.0, (n - 1) / sigma)
    ref = gaussian_filter1d(x, sigma, mode="reflect", truncate=truncate)
    np.testing.assert_allclose(gaussian_lowpass(x, sigma, truncate), ref, rtol=0, atol=1e-12)


def test_eq1_tail_equals_the_whole_signals_cost() -> None:
    t = np.arange(0.0, 12.0, 1.0 / FS)
    a = 9.81 + np.sin(2 * np.pi * 1.3 * t) + 0.3 * np.random.default_rng(0).normal(size=t.size)
    whole = traversability_cost(a, FS)
    for n, end in ((20, None), (64, None), (65, None), (7, 1000)):
        e = t.size if end is None else end
        np.testing.assert_allclose(traversability_cost_tail(a, FS, CostConfig(), n, end), whole[e - n:e],
                                   rtol=1e-10)
    np.testing.assert_allclose(wavelet_power_tail(a, FS, CostConfig(), 20), wavelet_power(a, FS)[:, -20:], rtol=1e-10)


def test_online_cost_per_control_period_equals_the_batch_cost() -> None:
    """OffRoad-v0's reward: 20 IMU rows a step into a 12 s buffer, the cost of the newest 20."""
    t = np.arange(0.0, 15.0, 1.0 / FS)
    rng = np.random.default_rng(3)
    imu = np.zeros((t.size, 7))
    imu[:, 0] = t
    imu[:, 3] = 9.81 + np.where((t % 3.0) < 0.2, 4.0, 0.0) + 0.2 * rng.normal(size=t.size)
    imu[:, 4:7] = 0.05 * rng.normal(size=(t.size, 3))
    online = OnlineCost(FS, buffer_s=12.0)
    for k in range(0, t.size, 20):
        online.push(imu[k:k + 20])
        if k % 400 or k == 0:
            continue
        lo = max(0, k + 20 - 2400)
        buf = imu[lo:k + 20]
        tt, c = online.recent(20 / FS)
        ref = traversability_cost(buf[:, 3], FS)
        keep = (buf[:, 0] > buf[-1, 0] - 20 / FS)
        np.testing.assert_array_equal(tt, buf[keep, 0])
        np.testing.assert_allclose(c, ref[keep], rtol=1e-10)
        # the adaptation's labels: above each wheel, settled by 1 s, 5 s wide
        tt, cw = online.recent(5.0, 1.0, wheels=(2.9, 1.65))
        _, refw = wheel_costs_from_imu(buf, 2.9, 1.65)
        keep = (buf[:, 0] > buf[-1, 0] - 6.0) & (buf[:, 0] <= buf[-1, 0] - 1.0)
        np.testing.assert_allclose(cw, refw[:, keep], rtol=1e-10)


_OTHER_THREADS_SCRIPT = """
import os, sys, time
import numpy as np
from traversability.labels import OnlineCost
t = np.arange(0.0, 12.0, 0.005)
imu = np.zeros((t.size, 7)); imu[:, 0] = t
imu[:, 3] = 9.81 + np.random.default_rng(0).normal(size=t.size)
cost = OnlineCost(200.0, buffer_s=12.0); cost.push(imu)
def ticks():
    out = {}
    for tid in os.listdir(f"/proc/{os.getpid()}/task"):
        f = open(f"/proc/{os.getpid()}/task/{tid}/stat").read().rsplit(")", 1)[1].split()
        out[tid] = int(f[11]) + int(f[12])
    return out
before = ticks()
for _ in range(100):
    cost.recent(0.1)
time.sleep(0.3)
after = ticks()
me = str(os.getpid())
print(sum(v - before.get(k, 0) for k, v in after.items() if k != me))
"""


@pytest.mark.skipif(not os.path.exists("/proc/self/task") or (os.cpu_count() or 1) < 2,
                    reason="needs Linux's per-thread CPU times and two CPUs")
def test_the_streaming_cost_keeps_to_its_own_thread() -> None:
    """The reward's cost runs on the env's core alone: no BLAS worker thread (which spins on
    another core, the real-time planner's) takes CPU time while it runs."""
    out = subprocess.run([sys.executable, "-c", _OTHER_THREADS_SCRIPT], capture_output=True, text=True,
                         timeout=120, check=True)
    assert int(out.stdout.strip().splitlines()[-1]) <= 5, out.stdout  # clock ticks (10 ms) of the other threads
