"""The numerical kernels of eq. 1: PyWavelets' continuous wavelet transform with its discretised
wavelets kept between calls, the transform of only the newest samples, and a Gaussian low-pass by
FFT.

:func:`cwt` returns what ``pywt.cwt(data, scales, wavelet, method="fft")`` returns (the same
discretised wavelet, ``integrate_wavelet`` at pywt's default precision 12, the same FFT length and
cropping; equal to floating-point rounding, tested), but integrates the wavelet and transforms each
scale's kernel once per (wavelet, scales, length) instead of on every call: on a 12 s, 200 Hz
buffer at the six scales of eq. 1 (0.16-5.12 Hz), padded to 9,900 samples, pywt.cwt took 16 ms a
call on one AMD EPYC core and this 6 ms.

:func:`cwt_tail` gives the last ``n`` columns of :func:`cwt` by direct convolution, in
O(n x kernel length) instead of O(L log L) for the whole signal: what a streaming cost needs each
control period (the reward of OffRoad-v0: the newest 0.1 s of a 12 s buffer).

:func:`gaussian_lowpass` equals ``scipy.ndimage.gaussian_filter1d(x, sigma, mode="reflect",
truncate=t)``, by FFT convolution of the mirror-padded signal: the gravity removal of eq. 1 uses
a kernel as long as the signal (std 5 s at 200 Hz), where scipy's direct O(N r) correlation took
longer than the wavelet transform.
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import pywt
from scipy import fft as sfft

PRECISION = 12
"""``integrate_wavelet`` precision (2^12 points), pywt.cwt's default."""


@lru_cache(maxsize=16)
def scale_kernels(wavelet: str, scales: tuple[float, ...]) -> tuple[np.ndarray, ...]:
    """Per scale, the reversed integrated wavelet pywt.cwt convolves with (complex128, read-only).

    ``scales`` in samples (positive). A complex wavelet's integral is conjugated as pywt does."""
    if not scales or any(not (math.isfinite(s) and s > 0) for s in scales):
        raise ValueError(f"scales must be finite and > 0, got {scales}")
    w = pywt.ContinuousWavelet(wavelet)
    int_psi, x = pywt.integrate_wavelet(w, precision=PRECISION)
    int_psi = np.conj(int_psi) if w.complex_cwt else int_psi
    int_psi = np.asarray(int_psi, dtype=np.complex128)
    step = x[1] - x[0]
    out = []
    for scale in scales:
        j = (np.arange(scale * (x[-1] - x[0]) + 1) / (scale * step)).astype(int)
        j = j[j < int_psi.size]
        k = np.ascontiguousarray(int_psi[j][::-1])
        k.setflags(write=False)
        out.append(k)
    return tuple(out)


@lru_cache(maxsize=8)  # a 90 s episode's six spectra take ~4 MB
def _kernel_spectra(wavelet: str, scales: tuple[float, ...], length: int) -> tuple[tuple[int, np.ndarray], ...]:
    """Per scale ``(fft size, kernel spectrum)`` for a signal of ``length`` samples."""
    spectra = []
    for k in scale_kernels(wavelet, scales):
        size = sfft.next_fast_len(length + k.size - 1)
        spec = sfft.fft(k, size)
        spec.setflags(write=False)
        spectra.append((size, spec))
    return tuple(spectra)


def _as_signals(data: np.ndarray) -> np.ndarray:
    a = np.asarray(data, dtype=np.float64)
    if a.ndim not in (1, 2) or a.shape[-1] < 1:
        raise ValueError(f"data must be (T,) or (B, T) with T >= 1, got shape {a.shape}")
    return a


def cwt(data: np.ndarray, scales: np.ndarray, wavelet: str) -> np.ndarray:
    """``pywt.cwt(data, scales, wavelet, method="fft")[0]``: shape ``(n_scales, T)`` for data
    ``(T,)``, ``(n_scales, B, T)`` for ``(B, T)``; complex128 (the wavelets of eq. 1 are complex;
    a real wavelet's result is returned complex with zero imaginary part)."""
    a = _as_signals(data)
    key = tuple(float(s) for s in np.atleast_1d(scales))
    length = a.shape[-1]
    out = np.empty((len(key),) + a.shape, dtype=np.complex128)
    kernels, spectra = scale_kernels(wavelet, key), _kernel_spectra(wavelet, key, length)
    data_spectra: dict[int, np.ndarray] = {}  # one transform of the data per FFT size, as pywt
    for i, (scale, k, (size, spec)) in enumerate(zip(key, kernels, spectra)):
        if size not in data_spectra:
            data_spectra[size] = sfft.fft(a, size, axis=-1)
        conv = sfft.ifft(data_spectra[size] * spec, axis=-1)[..., : length + k.size - 1]
        coef = -math.sqrt(scale) * np.diff(conv, axis=-1)
        d = (coef.shape[-1] - length) / 2.0
        if d < 0:
            raise ValueError(f"scale {scale} is too small for the wavelet's discretisation (pywt refuses it too)")
        out[i] = coef[..., math.floor(d): coef.shape[-1] - math.ceil(d)]
    return out


def cwt_tail(data: np.ndarray, scales: np.ndarray, wavelet: str, n: int, end: int | None = None) -> np.ndarray:
    """Columns ``[end - n, end)`` of :func:`cwt` (``end`` defaults to the signal's length), shape
    ``(n_scales, n)`` for data ``(T,)``: each by a direct sum over the kernel, so the cost grows
    with ``n``, not with the signal's length."""
    a = np.asarray(data, dtype=np.float64)
    if a.ndim != 1:
        raise ValueError(f"data must be (T,), got shape {a.shape}")
    length = a.size
    end = length if end is None else int(end)
    if not (1 <= n <= end <= length):
        raise ValueError(f"need 1 <= n <= end <= T, got n={n}, end={end}, T={length}")
    key = tuple(float(s) for s in np.atleast_1d(scales))
    out = np.empty((len(key), n), dtype=np.complex128)
    for i, (scale, k) in enumerate(zip(key, scale_kernels(wavelet, key))):
        m = k.size
        # full convolution conv[q] = sum_t a[q - t] k[t]; coef[p] = -sqrt(s) (conv[p+1] - conv[p]),
        # cropped by floor(d), d = (m - 2) / 2 (pywt's centring of the length-(T + m - 2) result)
        q0 = end - n + math.floor((m - 2) / 2.0)
        lo, hi = q0 - (m - 1), q0 + n + 1  # a-indices the n + 1 sums touch
        seg = np.zeros(hi - lo, dtype=np.float64)
        s_lo, s_hi = max(lo, 0), min(hi, length)
        if s_hi > s_lo:
            seg[s_lo - lo: s_hi - lo] = a[s_lo:s_hi]
        # conv[q0 .. q0 + n]: row r of the sliding window against the reversed kernel, tap j reading
        # seg[r + j]; only the taps that meet the signal somewhere (the low scales' kernels are longer
        # than the padded buffer). Summed by einsum's own loops, not np.convolve / np.dot / matmul:
        # OpenBLAS threads dot products this long, and its spinning worker thread (neither pinned nor
        # niced) took the core a real-time planner was pinned to (measured: OffRoad-v0's act() in the
        # loop 68 -> 100 ms, 15 % -> 98 % of the plans late).
        j0, j1 = max(0, s_lo - lo - n), min(m, s_hi - lo)
        win = np.lib.stride_tricks.sliding_window_view(seg, m)[:, j0:j1]
        kr = k[::-1][j0:j1]
        conv = np.einsum("ij,j->i", win, kr.real) + 1j * np.einsum("ij,j->i", win, kr.imag)
        out[i] = -math.sqrt(scale) * np.diff(conv)
    return out


def gaussian_lowpass(x: np.ndarray, sigma: float, truncate: float) -> np.ndarray:
    """``scipy.ndimage.gaussian_filter1d(x, sigma, mode="reflect", truncate=truncate)`` of a 1-D
    signal (samples), by FFT convolution of the mirror-padded signal (``sigma`` > 0 samples)."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 1 or x.size < 1:
        raise ValueError(f"x must be a non-empty 1-D array, got shape {x.shape}")
    if not (math.isfinite(sigma) and sigma > 0):
        raise ValueError(f"sigma must be finite and > 0 samples, got {sigma}")
    radius = int(truncate * float(sigma) + 0.5)
    if radius < 1:
        return x.copy()
    offs = np.arange(-radius, radius + 1, dtype=np.float64)
    phi = np.exp(-0.5 / (sigma * sigma) * offs ** 2)
    phi /= phi.sum()
    padded = np.pad(x, radius, mode="symmetric")
    size = sfft.next_fast_len(padded.size + phi.size - 1, real=True)
    full = sfft.irfft(sfft.rfft(padded, size) * sfft.rfft(phi, size), size)
    return full[phi.size - 1: padded.size]  # the "valid" part: x.size samples
