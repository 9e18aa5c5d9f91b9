"""ISO 2631-1:1997 frequency weighting Wk (vertical whole-body vibration) and VDV.

The weighting is the product of four analog filters (ISO 2631-1 Annex A,
Table A.2 parameters for Wk):

* band-limiting high-pass, 2nd-order Butterworth at f1 = 0.4 Hz,
* band-limiting low-pass, 2nd-order Butterworth at f2 = 100 Hz,
* acceleration-velocity transition ``(s + w3) / (s^2 + s w4/Q4 + w4^2) * w4^2/w3``
  with f3 = f4 = 12.5 Hz, Q4 = 0.63,
* upward step ``(s^2 + s w5/Q5 + w5^2) / (s^2 + s w6/Q6 + w6^2)`` with
  f5 = 2.37 Hz, Q5 = 0.91, f6 = 3.35 Hz, Q6 = 0.91 (gain (f5/f6)^2 ~ 0.5 below
  the step, 1 above it: this is what makes Wk(1 Hz) = 0.482 in Table 3).

The analog product is discretised with the bilinear transform, pre-warped at
6.25 Hz (near the weighting's maximum, where vehicle body motion lives),
and applied as second-order sections along the time axis (vectorised over a
batch).
"""

from __future__ import annotations

import functools

import numpy as np

# Table A.2 of ISO 2631-1:1997, weighting Wk.
WK = {"f1": 0.4, "f2": 100.0, "f3": 12.5, "f4": 12.5, "Q4": 0.63,
      "f5": 2.37, "Q5": 0.91, "f6": 3.35, "Q6": 0.91}


def wk_analog(params: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Numerator and denominator polynomials (in s) of the analog Wk weighting."""
    p = dict(WK if params is None else params)
    w = {k: 2 * np.pi * v for k, v in p.items() if k.startswith("f")}
    q1 = q2 = 1 / np.sqrt(2)
    hp = ([1.0, 0.0, 0.0], [1.0, w["f1"] / q1, w["f1"] ** 2])
    lp = ([w["f2"] ** 2], [1.0, w["f2"] / q2, w["f2"] ** 2])
    tr = (np.array([1.0, w["f3"]]) * w["f4"] ** 2 / w["f3"],
          [1.0, w["f4"] / p["Q4"], w["f4"] ** 2])
    st = ([1.0, w["f5"] / p["Q5"], w["f5"] ** 2], [1.0, w["f6"] / p["Q6"], w["f6"] ** 2])
    num, den = np.array([1.0]), np.array([1.0])
    for b, a in (hp, lp, tr, st):
        num, den = np.polymul(num, b), np.polymul(den, a)
    return num, den


def wk_magnitude(f: np.ndarray) -> np.ndarray:
    """|Wk(j 2 pi f)| of the analog weighting."""
    num, den = wk_analog()
    s = 2j * np.pi * np.asarray(f, dtype=float)
    return np.abs(np.polyval(num, s) / np.polyval(den, s))


@functools.lru_cache(maxsize=16)
def _wk_sos_cached(fs: float) -> np.ndarray:
    import scipy.signal  # deferred: keeps the CLI's start-up light

    num, den = wk_analog()
    z, p, k = scipy.signal.tf2zpk(num, den)
    f0 = 6.25  # pre-warp frequency (Hz), near the maximum of Wk
    warp = np.tan(np.pi * f0 / fs) / (np.pi * f0 / fs)
    zd, pd, kd = scipy.signal.bilinear_zpk(z / warp, p / warp,
                                            k * warp ** (len(p) - len(z)), fs)
    return scipy.signal.zpk2sos(zd, pd, kd)


def wk_sos(fs: float) -> np.ndarray:
    """Second-order sections of the digital Wk weighting at sample rate ``fs`` (Hz).

    The low-pass corner (100 Hz) must be below Nyquist; below ~400 Hz sampling
    the band-limiting low-pass is distorted by the bilinear warping, so we
    require ``fs >= 250`` Hz.
    """
    if not (np.isfinite(fs) and fs >= 250):
        raise ValueError(f"Wk weighting needs a sample rate >= 250 Hz; got {fs!r}")
    return _wk_sos_cached(float(fs)).copy()  # callers may not alter the cached one


def wk_filter(a: np.ndarray, fs: float, axis: int = -1) -> np.ndarray:
    """Frequency-weighted acceleration a_w (same units as ``a``), zero initial state."""
    import scipy.signal

    return scipy.signal.sosfilt(wk_sos(fs), np.asarray(a, dtype=float), axis=axis)


def weighted_rms(a: np.ndarray, fs: float, axis: int = -1) -> np.ndarray:
    """ISO 2631-1 eq. (1): RMS of the Wk-weighted acceleration over the record (m/s^2)."""
    aw = wk_filter(a, fs, axis)
    return np.sqrt(np.mean(aw ** 2, axis=axis))


def vdv(a: np.ndarray, fs: float, axis: int = -1, weighted: bool = True) -> np.ndarray:
    """Vibration dose value (ISO 2631-1 eq. (9)): (int a_w^4 dt)^(1/4), m/s^1.75."""
    aw = wk_filter(a, fs, axis) if weighted else np.asarray(a, dtype=float)
    return (np.sum(aw ** 4, axis=axis) / fs) ** 0.25
