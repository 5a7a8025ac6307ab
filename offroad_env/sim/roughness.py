"""Stationary ground roughness between the features: an ISO 8608-style random profile per region.

Real unpaved roads and grassland vibrate a vehicle continuously, not only at discrete bumps; ISO
8608 classifies road profiles by their displacement power spectral density

    G_d(n) = G_d(n_0) (n / n_0)^(-w),   n_0 = 0.1 cycles/m,  w = 2,

with ``G_d(n_0)`` from 16e-6 m^3 (class A, good paved road) to 4096e-6 m^3 (class E, very poor
unpaved ground), each class 4x the one before it. Driven at speed ``v`` the profile's temporal
displacement spectrum is ``G_d(f / v) / v``, so the vertical *acceleration* power a wheel sees,
``(2 pi f)^4 G_d(n_0) n_0^2 v / f^2``, grows linearly with speed: on rough ground the eq. 1 cost
grows with speed, as on real ground.

The field is an isotropic Gaussian random field made by FFT filtering of white noise: a 2-D
spectrum ``~ |k|^-(w + 1)`` has 1-D profiles (any straight line through it) of slope ``-w``. It is
band-limited to wavelengths ``[min_wavelength, max_wavelength]`` (the base heightfield resolves
nothing shorter than two of its samples; longer waves are the base undulation's), normalised to unit
profile variance, and scaled per point by the profile standard deviation of the ISO class of the
region beneath, ``sigma^2 = G_d(n_0) n_0^2 (1 / n_min - 1 / n_max)`` [m^2] (the integral of
``G_d`` over the band), smoothed over ``blend`` metres so that region borders do not step.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter

N0 = 0.1  # cycles/m, ISO 8608 reference spatial frequency
WAVINESS = 2.0  # ISO 8608 exponent w of G_d(n) ~ n^-w

ISO_8608_CLASSES: dict[str, float] = {
    "A": 16e-6, "B": 64e-6, "C": 256e-6, "D": 1024e-6, "E": 4096e-6, "F": 16384e-6,
}
"""Geometric-mean ``G_d(n_0)`` [m^3] of the ISO 8608 road classes A-F."""


def profile_std(gd_n0: float, min_wavelength: float, max_wavelength: float) -> float:
    """Standard deviation [m] of a profile with ``G_d(n) = gd_n0 (n / n_0)^-2`` over the band of
    wavelengths ``[min_wavelength, max_wavelength]`` m."""
    if not (gd_n0 >= 0 and 0 < min_wavelength < max_wavelength):
        raise ValueError(f"profile_std: need gd_n0 >= 0 and 0 < min_wavelength < max_wavelength, got "
                         f"{gd_n0}, {min_wavelength}, {max_wavelength}")
    return float(np.sqrt(gd_n0 * N0**2 * (max_wavelength - min_wavelength)))


def unit_roughness_field(rng: np.random.Generator, n: int, resolution: float, min_wavelength: float,
                         max_wavelength: float) -> np.ndarray:
    """An ``(n, n)`` isotropic random field [unitless] whose straight-line profiles have a ``n^-2``
    spectrum between the two wavelengths [m] and unit variance.

    ``resolution`` [m] is the sample spacing; ``min_wavelength`` must be >= two samples.
    """
    if min_wavelength < 2 * resolution - 1e-9:
        raise ValueError(f"min_wavelength {min_wavelength} m is shorter than two samples of {resolution} m")
    m = int(2 ** np.ceil(np.log2(n + max_wavelength / resolution)))  # padding: no wrap-around repeat
    k = np.fft.fftfreq(m, d=resolution)  # cycles/m
    kk = np.hypot(k[:, None], k[None, :])
    band = (kk >= 1.0 / max_wavelength) & (kk <= 1.0 / min_wavelength)
    amp = np.zeros_like(kk)
    amp[band] = kk[band] ** (-(WAVINESS + 1.0) / 2.0)
    noise = rng.standard_normal((m, m))
    field = np.fft.ifft2(np.fft.fft2(noise) * amp).real[:n, :n]
    return (field - field.mean()) / field.std()


def roughness_heights(rng: np.random.Generator, axis: np.ndarray, profile_sigma: np.ndarray,
                      min_wavelength: float, max_wavelength: float, blend: float) -> np.ndarray:
    """Roughness heights [m] on the square grid ``axis x axis`` (row = y, column = x).

    ``profile_sigma (n, n)`` [m] is the target profile standard deviation at each sample (the ISO
    class of the region beneath, :func:`profile_std`); it is smoothed with a Gaussian of ``blend`` m
    before it scales the unit field.
    """
    n = axis.size
    res = float(axis[1] - axis[0])
    if profile_sigma.shape != (n, n):
        raise ValueError(f"profile_sigma must have shape {(n, n)}, got {profile_sigma.shape}")
    if not np.any(profile_sigma > 0):
        return np.zeros((n, n))
    sigma = gaussian_filter(profile_sigma.astype(np.float64), blend / res, mode="nearest") if blend > 0 else profile_sigma
    return sigma * unit_roughness_field(rng, n, res, min_wavelength, max_wavelength)


def profile_spectrum_slope(heights: np.ndarray, resolution: float, min_wavelength: float,
                           max_wavelength: float) -> float:
    """Log-log slope of the mean row-profile periodogram of ``heights`` inside the band (~ -w)."""
    rows = heights - heights.mean(axis=1, keepdims=True)
    n = rows.shape[1]
    psd = (np.abs(np.fft.rfft(rows * np.hanning(n), axis=1)) ** 2).mean(axis=0)
    f = np.fft.rfftfreq(n, d=resolution)
    sel = (f >= 1.5 / max_wavelength) & (f <= 0.7 / min_wavelength)
    return float(np.polyfit(np.log(f[sel]), np.log(psd[sel]), 1)[0])
