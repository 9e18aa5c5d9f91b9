"""The information criterion of model choice, in one place (diagnosis, lab, road families).

Two forms of one Gaussian likelihood, and when each is used:

* :func:`gaussian_bic` -- the absolute BIC of one fit, each channel's noise variance
  profiled out: ``sum_c n_c ln(SS_c / n_c) + k ln n``. It does not depend on the weights a
  fit whitened by, so fits that each re-estimated their weights compare (the road's shape
  families, :meth:`halfcar.calibration.fit.FitResult.bic`). It is what the reports print as "BIC".
* :func:`delta_bic` -- the *comparison* of a richer model with a simpler one on the same
  drives, whitened by the same measured sensor noise (the diagnosis, the lab loop):
  ``dBIC = (chi2_rich - chi2_simple) / c_hat + (k_rich - k_simple) ln n``, with ``c_hat``
  the over-dispersion of the richer model (:func:`dispersion`), as in QAIC / QBIC
  (Burnham & Anderson, *Model selection and multimodel inference*, 2002, sec. 6.2).

Why the over-dispersion: when the richer model still leaves a residual far above the noise,
that residual is model error, not noise -- larger than the noise *and* smooth (correlated over
many samples). The profiled BIC then turns any small relative gain of a huge residual into a
large dBIC (``n ln(RSS_b / RSS_e)``: a fit % from 59.0 to 59.5 on 900 samples is -15), so an
effect "wins" by absorbing a sliver of an error it does not explain. Dividing the chi-square
gain by ``c_hat = max(1, reduced chi2) x tau`` -- the residual's variance above the noise and
its integrated autocorrelation time (the samples per independent piece of information, as the
effective sample size of a correlated series) -- counts the gain in units of what the
remaining misfit itself scatters by. A model that reaches the noise (reduced chi2 ~ 1, white
residual: ``c_hat`` ~ 1) is judged by the plain known-variance BIC; a model leaving 9x the
noise in a smooth residual needs a gain ~ 50x larger to count the same.
"""

from __future__ import annotations

import math

import numpy as np

#: At most this many lags enter :func:`autocorrelation_time` (more than a body mode at 100 Hz).
MAX_LAG = 200


def gaussian_bic(terms, k: int, n: int | None = None) -> float:
    """BIC of a Gaussian fit with one unknown noise variance per channel (profiled out).

    Parameters
    ----------
    terms : iterable of ``(n_c, SS_c)``: samples and residual sum of squares per channel.
    k : number of fitted parameters (the caller decides whether the variances count).
    n : total samples for the penalty (default: the sum of ``n_c``).

    Returns
    -------
    float
        ``sum_c n_c ln(SS_c / n_c) + k ln n``.
    """
    terms = list(terms)
    n = sum(nc for nc, _ in terms) if n is None else n
    return float(sum(nc * math.log(max(ss, 1e-300) / nc) for nc, ss in terms)
                 + k * math.log(max(n, 1)))


def autocorrelation_time(e, max_lag: int = MAX_LAG) -> float:
    """Integrated autocorrelation time ``tau = 1 + 2 sum_l rho_l`` of a series (>= 1).

    The sum runs over the initial positive sequence of the sample autocorrelation (it stops
    at the first lag whose correlation is not positive), at most ``max_lag`` lags: 1 for
    white noise, ~ the number of samples per independent value for a smooth residual.
    """
    e = np.asarray(e, float)
    e = e - e.mean()
    n = e.size
    if n < 4:
        return 1.0
    var = float(e @ e)
    if var <= 0:
        return 1.0
    m = min(max_lag, n // 2)
    # all lags at once by FFT (O(n log n)); zero-padded so it is not circular
    f = np.fft.rfft(e, 2 * n)
    ac = np.fft.irfft(f * np.conj(f))[1:m + 1] / var
    stop = np.nonzero(ac <= 0)[0]
    ac = ac[:stop[0]] if stop.size else ac
    return float(max(1.0 + 2.0 * float(ac.sum()), 1.0))


def dispersion(segments, dof: int) -> dict:
    """Over-dispersion ``c_hat`` of a fit's whitened residual (see the module's docstring).

    Parameters
    ----------
    segments : whitened residual per drive and channel (each one time series).
    dof : degrees of freedom ``n - k`` of the fit.

    Returns
    -------
    dict
        ``reduced_chi2`` (chi2 / dof), ``tau`` (integrated autocorrelation time, each
        channel's weighted by its chi-square) and ``c_hat = max(1, reduced_chi2) * tau``.
    """
    segs = [np.asarray(s, float) for s in segments if np.asarray(s).size]
    chi = np.array([float(s @ s) for s in segs])
    total = float(chi.sum())
    red = total / max(dof, 1)
    taus = np.array([autocorrelation_time(s) for s in segs]) if segs else np.ones(1)
    tau = float(np.sum(taus * chi) / total) if total > 0 else 1.0
    return {"reduced_chi2": red, "tau": tau, "c_hat": max(1.0, red) * tau}


def delta_bic(chi2: float, chi2_ref: float, k: int, k_ref: int, n: int,
              c_hat: float = 1.0) -> float:
    """Over-dispersion-corrected dBIC of a model against a reference on the same data.

    ``(chi2 - chi2_ref) / c_hat + (k - k_ref) ln n``; both chi-squares whitened by the same
    noise, ``c_hat`` that of the richer model (:func:`dispersion`). Negative: the model is
    preferred; below -10 "very strong" evidence on Kass & Raftery's scale.
    """
    return float((chi2 - chi2_ref) / max(c_hat, 1.0) + (k - k_ref) * math.log(max(n, 1)))


#: Temperature of the diagnosis' model probabilities, ``exp(-dBIC / (2 T))``: the plain BIC
#: weights (T = 1) claimed >= 0.999 on almost every named effect and were right 39/41 there.
#: Fitted (least mean log loss of the named-effect claims, ``fit_temperature``) by
#: ``bench/bench_diagnosis_calibration.py --analyse calib_run.jsonl calib_run_s6.jsonl`` on the
#: even-indexed drives of the calibration bench (seed 0; the 88 rows of the run at 388ee24 and
#: 113 rows of the run at 6cf40ec, 2026-12-24 02:16 UTC: 46 claims, 5 wrong): T = 58.7. On the
#: odd drives (49 claims, 1 wrong; 99 drives) log loss 0.386 -> 0.117 and confident-wrong
#: (claim >= 0.95) 8/99 -> 1/99 (docs/diagnose.md "How well calibrated"). Kept at 59 after the
#: later runs (seed 0 at 1af3cda, seed 1 at 353b576) by the goal, not the log loss: the log
#: loss of library claims wants T = 2-23 and moves from run to run (one wrong claim in 50
#: decides it), while out-of-library drives, which it never sees, get confident library claims
#: below T ~ 40-59 (seed 1: 3 at T = 23, 1 at T = 59; seed 0: 1 at T = 23, 0 at 40).
WEIGHT_TEMPERATURE = 59.0


def weights(deltas: dict, temperature: float = 1.0) -> dict:
    """Model probabilities ``exp(-dBIC / (2 T))`` normalised (T = 1: the BIC weights).

    ``deltas``: name -> dBIC against a common reference (the reference itself at 0).
    ``temperature``: T (the diagnosis passes :data:`WEIGHT_TEMPERATURE`, its calibration).
    Non-finite entries get 0.
    """
    if not temperature > 0:
        raise ValueError(f"temperature = {temperature!r}: must be > 0")
    fin = {k: v for k, v in deltas.items() if v is not None and math.isfinite(v)}
    if not fin:
        return {k: float("nan") for k in deltas}
    lo = min(fin.values())
    w = {k: math.exp(-0.5 * (v - lo) / temperature) for k, v in fin.items()}
    s = sum(w.values())
    return {k: (w[k] / s if k in w else 0.0) for k in deltas}


__all__ = ["MAX_LAG", "WEIGHT_TEMPERATURE", "autocorrelation_time", "delta_bic", "dispersion",
           "gaussian_bic", "weights"]
