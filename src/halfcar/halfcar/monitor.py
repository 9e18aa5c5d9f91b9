"""Online model-vs-measurement residual monitor (the core of the residual_monitor node).

The calibrated model's prediction of the raw IMU channels (gyro y and
accelerometer z) is computed once, as a function of time since the front tyre
meets the bump. Online, the monitor

1. finds the bump arrival: the first sample whose deviation from the
   pre-bump baseline exceeds ``detect_sigma`` noise standard deviations, minus
   the latency the same detector has on the noiseless model prediction; after
   ``align_time`` more seconds it refines the arrival by least squares over a
   grid of shifts (a 10 Hz phone quantises the first guess to 0.1 s);
2. aligns the prediction and forms the residual ``measured - model``,
   normalised by each channel's noise standard deviation;
3. over a sliding window tests whether the residual still looks like noise
   (mean square against the chi-square quantile, and lag-1 whiteness);
4. when it does not, names the library effect whose *signature* (the change
   in prediction the effect makes) best matches the residual so far.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np
from scipy import stats

OK, WARN = "OK", "WARN"


@dataclass
class Prediction:
    """Model channels on a grid of time since bump arrival (s)."""

    tau: np.ndarray
    channels: dict[str, np.ndarray]  # name -> values on tau (e.g. "gyro_y", "accel_z")

    def at(self, tau):
        return {k: np.interp(tau, self.tau, v, left=v[0], right=v[-1])
                for k, v in self.channels.items()}


@dataclass
class MonitorStatus:
    level: str
    message: str
    arrival: float | None
    residual: dict[str, float] = field(default_factory=dict)
    window_chi2: float = 0.0
    suspected_effect: str | None = None
    effect_scores: dict[str, float] = field(default_factory=dict)


class ResidualMonitor:
    """Sample-by-sample residual monitor; O(window) memory.

    Parameters
    ----------
    prediction : model channels vs time since arrival.
    noise_std : per-channel noise standard deviation (same keys as the prediction).
    signatures : effect name -> :class:`Prediction` of the change that effect makes.
    window : samples in the sliding test window.
    alpha : false-alarm probability of the window test.
    """

    def __init__(self, prediction: Prediction, noise_std: dict[str, float], *,
                 signatures: dict[str, Prediction] | None = None, window: int = 20,
                 alpha: float = 1e-3, detect_sigma: float = 6.0, baseline_samples: int = 5,
                 align_time: float = 1.0):
        missing = set(prediction.channels) - set(noise_std)
        if missing:
            raise ValueError(f"noise_std lacks channel(s) {sorted(missing)}")
        for k, v in noise_std.items():
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"noise_std[{k!r}] must be > 0; got {v!r}")
        if window < 3:
            raise ValueError(f"window must be >= 3 samples; got {window!r}")
        self.prediction = prediction
        self.noise_std = dict(noise_std)
        self.signatures = dict(signatures or {})
        self.window = window
        self.detect_sigma = detect_sigma
        self.baseline_samples = baseline_samples
        self.align_time = align_time
        n_ch = len(prediction.channels)
        self._chi2_limit = stats.chi2.ppf(1 - alpha, window * n_ch) / (window * n_ch)
        self._white_limit = stats.norm.ppf(1 - alpha / 2) / np.sqrt(window * n_ch)
        self._latency = self._detector_latency()
        self.reset()

    def reset(self):
        self.arrival = None
        self._aligned = False
        self._pending = []
        self._baseline = {k: [] for k in self.prediction.channels}
        self._recent = deque(maxlen=self.window)
        self._t_last = None
        # Running sums for the effect match: sum r*s and sum s*s per effect, and sum r*r.
        self._rs = dict.fromkeys(self.signatures, 0.0)
        self._ss = dict.fromkeys(self.signatures, 0.0)
        self._rr = 0.0
        self.samples = 0

    def _detector_latency(self) -> float:
        """How late the threshold detector fires on the noiseless prediction."""
        tau = self.prediction.tau
        dev = np.zeros_like(tau, dtype=bool)
        for k, v in self.prediction.channels.items():
            dev |= np.abs(v - v[0]) > self.detect_sigma * self.noise_std[k]
        after = tau[(tau >= 0) & dev]
        return float(after[0]) if after.size else 0.0

    def update(self, t: float, values: dict[str, float]) -> MonitorStatus:
        """Feed one sample (channel -> value); returns the current status."""
        if self._t_last is not None and t <= self._t_last:
            raise ValueError(f"timestamps must increase; got {t!r} after {self._t_last!r}")
        self._t_last = t
        self.samples += 1
        if self.arrival is None and not self._detect(t, values):
            return MonitorStatus(OK, "waiting for the bump", None)
        if not self._aligned:
            self._pending.append((t, dict(values)))
            if t - self._pending[0][0] < self.align_time:
                return MonitorStatus(OK, "bump detected; aligning the model", self.arrival)
            self._align()
            status = None
            for tp, vp in self._pending:
                status = self._residual(tp, vp)
            self._pending = []
            return status
        return self._residual(t, values)

    def _align(self):
        ts = np.array([p[0] for p in self._pending])
        shifts = self.arrival + np.linspace(-0.25, 0.25, 201)
        cost = np.zeros_like(shifts)
        for k in self.prediction.channels:
            y = np.array([p[1][k] for p in self._pending])
            model = np.interp(ts[None, :] - shifts[:, None], self.prediction.tau,
                              self.prediction.channels[k])
            cost += np.sum(((y - model) / self.noise_std[k]) ** 2, axis=1)
        self.arrival = float(shifts[np.argmin(cost)])
        self._aligned = True

    def _residual(self, t, values):
        tau = t - self.arrival
        model = self.prediction.at(tau)
        rv = np.array([(values[k] - model[k]) / self.noise_std[k] for k in model])
        self._recent.append(rv)
        for name, s in self.signatures.items():
            sig = s.at(tau)
            sv = np.array([sig[k] / self.noise_std[k] for k in model])
            self._rs[name] += float(rv @ sv)
            self._ss[name] += float(sv @ sv)
        self._rr += float(rv @ rv)
        return self._status(dict(zip(model, rv, strict=True)))

    def _detect(self, t, values) -> bool:
        """Threshold detection of the bump arrival against the pre-bump baseline."""
        if all(len(b) >= self.baseline_samples for b in self._baseline.values()):
            base = {k: np.median(b) for k, b in self._baseline.items()}
            if any(abs(values[k] - base[k]) > self.detect_sigma * self.noise_std[k]
                   for k in base):
                self.arrival = t - self._latency
                return True
        for k, b in self._baseline.items():
            b.append(values[k])
            del b[:-50]
        return False

    def _status(self, r):
        R = np.array(self._recent)
        chi2 = float(np.mean(R**2))
        white = True
        if len(R) >= 3:
            lag1 = float(np.sum(R[1:] * R[:-1]) / max(np.sum(R**2), 1e-12))
            white = abs(lag1) < 3 * self._white_limit
        scores = {}
        for name in self.signatures:
            if self._ss[name] > 0 and self._rr > 0:
                scores[name] = self._rs[name] / np.sqrt(self._ss[name] * self._rr)
        full = len(R) == self.window
        bad = full and (chi2 > self._chi2_limit or not white)
        suspect = None
        if bad and scores:
            best = max(scores, key=lambda k: abs(scores[k]))
            if abs(scores[best]) > 0.3:
                suspect = best
        if bad:
            why = (f"residual mean square {chi2:.1f} x noise (limit {self._chi2_limit:.2f})"
                   if chi2 > self._chi2_limit else "residual is not white")
            msg = f"model disagrees with the measurement: {why}"
            msg += f"; leading suspect: {suspect}" if suspect else "; no library effect matches"
        else:
            msg = "residual consistent with sensor noise"
        return MonitorStatus(WARN if bad else OK, msg, self.arrival, dict(r), chi2, suspect,
                             {k: float(v) for k, v in scores.items()})


CHANNELS = ("gyro_y", "accel_z")


def predict_channels(params, road, speed, *, mount=None, effects=(), rate: float = 200.0,
                     duration: float | None = None) -> Prediction:
    """Model gyro y and accelerometer z vs time since the front tyre meets the road feature."""
    from .nonlinear import observe, simulate_effects
    from .solver import LEAD_TIME

    feats = road.features
    if not feats:
        raise ValueError("the residual monitor needs a road with a discrete feature (a bump)")
    r = simulate_effects(params, road, speed, effects, rate=rate, duration=duration,
                         x0=feats[0][0] - LEAD_TIME * speed)
    obs = observe(r, r.t, effects, mount)
    return Prediction(r.t - LEAD_TIME, {"gyro_y": obs["gyro"][:, 1],
                                        "accel_z": obs["accel"][:, 2]})


def effect_signatures(params, road, speed, effects, *, mount=None, rate: float = 200.0):
    """Per effect: the change its presence makes to the predicted channels."""
    base = predict_channels(params, road, speed, mount=mount, rate=rate)
    out = {}
    for eff in effects:
        with_eff = predict_channels(params, road, speed, mount=mount, effects=[eff], rate=rate,
                                    duration=float(base.tau[-1] - base.tau[0]))
        n = min(len(base.tau), len(with_eff.tau))
        out[eff.name] = Prediction(base.tau[:n], {k: with_eff.channels[k][:n] - v[:n]
                                                  for k, v in base.channels.items()})
    return out
