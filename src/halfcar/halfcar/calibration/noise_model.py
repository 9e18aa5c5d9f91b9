"""Coloured background noise: a rough road under the bump as an autoregressive noise model.

A real road is not flat between the bumps: its ISO 8608 roughness shakes the body all the
time, and the model of the bump alone leaves that response in the residual. That residual is
*coloured* -- the body and wheel-hop modes filter the road -- so weighting it as white noise
per channel (the default) makes its chi-square huge and reads its slow swings as an effect.

Here the residual of a channel is modelled as an AR(p) process on the sample index,
``r_k = sum_j phi_j r_{k-j} + e_k`` with white innovations ``e_k`` of std ``sigma_e``, and
the fit's residual is whitened by the prediction-error filter
``e_k = (r_k - sum_j phi_j r_{k-j}) / sigma_e`` (:class:`ARNoise`; the first ``p``
samples use the lags they have). That is generalised least squares with the noise's own
covariance: the chi-square is a chi-square again (reduced ~1 when the model is right),
and the weights follow the noise spectrum instead of one level.

:func:`estimate_noise` fits the AR model per channel (Yule-Walker by the Levinson
recursion on the autocovariance pooled over the quiet stretches, away from the bump; the
order by BIC) from a fit's residual in SI units. A :class:`halfcar.calibration.measured_drive.Drive`
carries
it as ``noise_model`` and :class:`halfcar.calibration.problem.FitProblem` whitens with it.

The stamps of a phone are nearly, not exactly, uniform (jitter, dropped samples): the AR
model runs on the sample index, which is exact for a uniform record and an approximation
otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.signal

#: Highest AR order tried by :func:`estimate_noise`.
MAX_ORDER = 20
#: Fewest quiet samples a channel needs for its AR model (else the whole record is used).
MIN_QUIET = 60


@dataclass(frozen=True)
class ARNoise:
    """An AR(p) noise model of one channel: ``phi`` (p,) and the innovation std ``sigma``."""

    phi: tuple
    sigma: float

    def __post_init__(self):
        if not (math.isfinite(self.sigma) and self.sigma > 0):
            raise ValueError(f"AR noise sigma must be finite and > 0; got {self.sigma!r}")
        object.__setattr__(self, "phi", tuple(float(p) for p in self.phi))

    @property
    def order(self) -> int:
        return len(self.phi)

    @property
    def _a(self) -> np.ndarray:
        return np.concatenate([[1.0], -np.asarray(self.phi, float)])

    def whiten(self, r) -> np.ndarray:
        """Innovations ``(A(q) r) / sigma`` along the last axis (rows of a batch alike)."""
        return scipy.signal.lfilter(self._a, [1.0], np.asarray(r, float), axis=-1) / self.sigma

    def colour(self, e) -> np.ndarray:
        """The inverse of :meth:`whiten`: the residual whose innovations are ``e``."""
        return scipy.signal.lfilter([1.0], self._a, np.asarray(e, float) * self.sigma, axis=-1)

    @property
    def marginal_std(self) -> float:
        """Std of the stationary process (what white weighting would need)."""
        _, h = scipy.signal.dimpulse((np.array([1.0] + [0.0] * self.order), self._a, 1),
                                     n=4096)
        return float(self.sigma * np.sqrt(np.sum(np.asarray(h[0]) ** 2)))

    def to_dict(self) -> dict:
        return {"order": self.order, "phi": list(self.phi), "innovation_std": self.sigma,
                "marginal_std": self.marginal_std}


def _autocov(segments, maxlag):
    """Biased autocovariance pooled over segments (each demeaned), lags 0..maxlag."""
    acc = np.zeros(maxlag + 1)
    n = 0
    for x in segments:
        x = np.asarray(x, float)
        x = x - x.mean()
        m = x.size
        for k in range(min(maxlag, m - 1) + 1):
            acc[k] += x[:m - k] @ x[k:]
        n += m
    return acc / max(n, 1), n


def fit_ar(segments, max_order: int = MAX_ORDER) -> ARNoise:
    """AR model of the samples in ``segments`` (1-D arrays), order chosen by BIC.

    Yule-Walker by the Levinson-Durbin recursion on the pooled autocovariance; BIC
    ``n ln sigma_p^2 + p ln n`` over ``p = 0 .. max_order``.
    """
    segments = [np.asarray(s, float) for s in segments if np.size(s) > 1]
    if not segments:
        raise ValueError("AR noise: no samples to fit")
    gamma, n = _autocov(segments, max_order)
    if not gamma[0] > 0:
        raise ValueError("AR noise: the residual is constant")
    best = (math.log(gamma[0]) * n, (), gamma[0])
    phi = np.zeros(0)
    err = gamma[0]
    for p in range(1, max_order + 1):
        # Levinson-Durbin step
        k = (gamma[p] - phi @ gamma[1:p][::-1]) / err if p > 1 else gamma[1] / err
        if not abs(k) < 1:
            break
        phi = np.concatenate([phi - k * phi[::-1], [k]])
        err = err * (1 - k * k)
        if not err > 0:
            break
        bic = n * math.log(err) + p * math.log(n)
        if bic < best[0]:
            best = (bic, tuple(phi), err)
    return ARNoise(best[1], math.sqrt(best[2]))


def quiet_mask(t, t_bump: float, event_s: float, lead: float = 0.3,
               tail: float = 2.0) -> np.ndarray:
    """True away from the bump: before ``t_bump - lead`` and after
    ``t_bump + event_s + tail`` (``event_s``: the time both axles take to cross it).

    Before the bump the model is at rest, so the residual there is the background
    whatever the parameters; after it a misfit of the first (white) fit decays over a
    few body periods, hence the long ``tail``.
    """
    t = np.asarray(t, float)
    return (t < t_bump - lead) | (t > t_bump + event_s + tail)


def _runs(mask):
    """(start, stop) index pairs of the True runs of ``mask``."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    d = np.flatnonzero(np.diff(m.astype(int)))
    return list(zip(d[::2], d[1::2], strict=True))


def estimate_noise(residuals: dict, quiet=None, max_order: int = MAX_ORDER) -> dict:
    """Per channel an :class:`ARNoise` from residuals in SI units (channel -> (N,)).

    ``quiet`` (N,) bool selects the samples to learn from (the background, away from the
    event, see :func:`quiet_mask`); with fewer than :data:`MIN_QUIET` quiet samples the
    whole record is used.
    """
    out = {}
    for c, r in residuals.items():
        r = np.asarray(r, float)
        if quiet is not None and int(np.sum(quiet)) >= MIN_QUIET:
            segs = [r[a:b] for a, b in _runs(quiet)]
        else:
            segs = [r]
        out[c] = fit_ar(segs, max_order)
    return out


def coloured_drives(result, drives=None, max_order: int = MAX_ORDER) -> list:
    """The drives of a fit (:class:`halfcar.calibration.fit.FitResult`), each carrying the AR noise
    model of its residual on the quiet stretches (new drives; the fit's are not altered).
    ``drives`` (the same drives, e.g. copies with other noise levels) receive the models
    instead of the fit's own.

    Fit once without it (white weights), call this, and fit again on these drives: every
    later fit (a diagnosis' candidates too) whitens by the background it learned here,
    which stays fixed, so an effect's signature is not absorbed into the noise model.
    """
    prob = result.problem
    raw = prob.raw_residuals(result.problem_z)
    feats = prob.road.features
    bump_len = (feats[-1][1] - feats[0][0]) if feats else 0.0
    out = []
    targets = prob.drives if drives is None else list(drives)
    if len(targets) != len(prob.drives):
        raise ValueError(f"coloured_drives: the fit has {len(prob.drives)} drives, "
                         f"{len(targets)} given")
    for di, (d, target) in enumerate(zip(prob.drives, targets, strict=True)):
        nu = result.nuisance[di]
        v = d.speed * nu.get("speed_scale", 1.0)
        L = float(np.max(np.asarray(result.vehicle.wheelbase)))
        quiet = quiet_mask(d.t, nu["t_bump"], (L + bump_len) / v)
        out.append(target.with_noise_model(estimate_noise(raw[di], quiet, max_order)))
    return out


def innovations(drive, channel: str, residual) -> np.ndarray:
    """The SI residual of ``channel`` as its likelihood sees it: the AR innovations
    (``sigma_e`` times the whitened residual) when the drive has a noise model for it,
    else the residual itself. For a BIC or an RSS per channel on coloured noise."""
    nm = (getattr(drive, "noise_model", None) or {}).get(channel)
    r = np.asarray(residual, float)
    return r if nm is None else nm.whiten(r) * nm.sigma


def innovation_scale(drive, channel: str, sigma: float) -> float:
    """What multiplies a whitened residual of ``channel`` back to SI units for its
    likelihood: the AR innovation std under a noise model, else the white std ``sigma``."""
    nm = (getattr(drive, "noise_model", None) or {}).get(channel)
    return float(sigma) if nm is None else nm.sigma
