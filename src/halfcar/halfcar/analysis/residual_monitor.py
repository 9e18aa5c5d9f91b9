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
4. when it does not, explains the residual so far by least squares on
   *signatures* (the change in prediction an effect, or a small change of a
   vehicle parameter, makes): the parameter directions are fitted first (a
   mere mismatch is for calibration), then each effect is added with a
   non-negative amplitude, and the effect that lowers the residual sum of
   squares most, if significantly (chi-square, 1 degree of freedom) and by at
   least ``min_share`` of what the recalibrated model leaves beyond noise, is
   named the leading suspect.

Before comparing, each channel's pre-bump level is subtracted (``remove_bias``):
a phone's gyro bias or static tilt would otherwise look like a model error.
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
    """What :meth:`ResidualMonitor.update` says after a sample.

    ``residual`` is the latest sample's normalised residual; ``window_chi2`` the
    window's mean square; ``effect_scores`` (while WARN) the drop of the residual
    sum of squares each candidate effect gives beyond the parameter fit, in noise
    variances.
    """

    level: str
    message: str
    arrival: float | None
    residual: dict[str, float] = field(default_factory=dict)
    window_chi2: float = 0.0
    suspected_effect: str | None = None
    effect_scores: dict[str, float] = field(default_factory=dict)
    #: ``(t, residual)`` of every sample resolved by the update that returned this status.
    resolved: list = field(default_factory=list)
    #: True when this sample's stamp went back and the monitor started afresh.
    reset: bool = False


class ResidualMonitor:
    """Sample-by-sample residual monitor; O(window) memory, O(signatures^2) work per sample.

    Parameters
    ----------
    prediction : model channels vs time since arrival; its first value is the model at rest.
    noise_std : per-channel noise standard deviation (same keys as the prediction).
    signatures : effect name -> :class:`Prediction` of the change that effect makes at a
        reference magnitude (:func:`effect_signatures`). An effect is matched with a
        non-negative amplitude (a physical effect cannot act backwards).
    parameters : parameter name -> :class:`Prediction` of the change a small relative
        change of that vehicle parameter makes (:func:`parameter_signatures`). Fitted with
        either sign, first: a mere parameter mismatch is for calibration, not an effect.
    window : samples in the sliding test window.
    alpha : false-alarm probability of each test (window mean square, lag-1 whiteness,
        and the significance of an effect's reduction of the residual sum of squares).
    detect_sigma : bump detection threshold in noise standard deviations.
    baseline_samples : pre-bump samples needed before the detector is armed.
    align_time : seconds of data after detection used to refine the arrival.
    min_share : an effect is named only if it also explains at least this share of
        what the recalibrated model leaves beyond noise (a large parameter mismatch that
        the linear parameter directions fit imperfectly is not blamed on an effect).
    remove_bias : subtract each channel's pre-bump level (the sensor's bias, and the phone's
        static tilt on the accelerometer) and compare changes from rest; a constant
        offset between model and sensor is then invisible, as it is online anyway.
    """

    def __init__(self, prediction: Prediction, noise_std: dict[str, float], *,
                 signatures: dict[str, Prediction] | None = None,
                 parameters: dict[str, Prediction] | None = None, window: int = 20,
                 alpha: float = 1e-3, detect_sigma: float = 6.0, baseline_samples: int = 5,
                 align_time: float = 1.0, remove_bias: bool = True, min_share: float = 0.3):
        missing = set(prediction.channels) - set(noise_std)
        if missing:
            raise ValueError(f"noise_std lacks channel(s) {sorted(missing)}")
        for k, v in noise_std.items():
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"noise_std[{k!r}] must be > 0; got {v!r}")
        if not (isinstance(window, int | np.integer) and window >= 3):
            raise ValueError(f"window must be an integer >= 3 samples; got {window!r}")
        if not 0 < alpha < 1:
            raise ValueError(f"alpha must be in (0, 1); got {alpha!r}")
        if not (np.isfinite(detect_sigma) and detect_sigma > 0):
            raise ValueError(f"detect_sigma must be > 0; got {detect_sigma!r}")
        if not (isinstance(baseline_samples, int | np.integer) and baseline_samples >= 1):
            raise ValueError(f"baseline_samples must be an integer >= 1; got {baseline_samples!r}")
        if not (np.isfinite(align_time) and align_time >= 0):
            raise ValueError(f"align_time must be >= 0 s; got {align_time!r}")
        self.prediction = prediction
        self.noise_std = dict(noise_std)
        self.signatures = dict(signatures or {})
        self.parameters = dict(parameters or {})
        both = set(self.signatures) & set(self.parameters)
        if both:
            raise ValueError(f"names used both as effect and parameter signature: {sorted(both)}")
        self.window = int(window)
        self.alpha = alpha
        self.detect_sigma = detect_sigma
        self.baseline_samples = int(baseline_samples)
        self.align_time = align_time
        self.remove_bias = remove_bias
        if not 0 <= min_share < 1:
            raise ValueError(f"min_share must be in [0, 1); got {min_share!r}")
        self.min_share = min_share
        self._channels = list(prediction.channels)
        n_ch = len(self._channels)
        self._chi2_limit = stats.chi2.ppf(1 - alpha, self.window * n_ch) / (self.window * n_ch)
        # Lag-1 autocorrelation of white noise over n pairs is ~N(0, 1/n).
        self._white_limit = stats.norm.ppf(1 - alpha / 2) / np.sqrt((self.window - 1) * n_ch)
        self._effect_limit = stats.chi2.ppf(1 - alpha, 1)
        self._param_limit = stats.chi2.ppf(1 - alpha, max(len(self.parameters), 1))
        self._latency = self._detector_latency()
        # Signatures as changes from rest, so a bias-free residual is matched consistently.
        self._names = list(self.parameters) + list(self.signatures)
        self._sig = [self.parameters.get(n) or self.signatures[n] for n in self._names]
        self.reset()

    def reset(self):
        """Forget the bump and everything matched so far (a new drive)."""
        self.arrival = None
        self._aligned = False
        self._pending = []
        self._baseline = {k: [] for k in self._channels}
        self._offset = dict.fromkeys(self._channels, 0.0)
        self._recent = deque(maxlen=self.window)
        self._t_last = None
        # Running normal equations of the signature fit: G = S^T S, b = S^T r, rr = r^T r.
        n = len(self._names)
        self._G = np.zeros((n, n))
        self._b = np.zeros(n)
        self._rr = 0.0
        self._n_values = 0
        self.samples = 0
        self.last_match = None

    def _detector_latency(self) -> float:
        """How late the threshold detector fires on the noiseless prediction."""
        tau = self.prediction.tau
        dev = np.zeros_like(tau, dtype=bool)
        for k, v in self.prediction.channels.items():
            dev |= np.abs(v - v[0]) > self.detect_sigma * self.noise_std[k]
        after = tau[(tau >= 0) & dev]
        return float(after[0]) if after.size else 0.0

    def update(self, t: float, values: dict[str, float]) -> MonitorStatus:
        """Feed one sample (channel -> value); returns the current status.

        ``status.resolved`` lists ``(t, residual)`` of every sample whose residual this
        call produced (the samples buffered while aligning come out together). A
        repeated timestamp or a non-finite value raises ``ValueError`` (the sample is
        skipped); a timestamp before the previous one starts a new drive (reset).
        """
        bad = [k for k in self._channels if not np.isfinite(values.get(k, np.nan))]
        if not np.isfinite(t) or bad:
            raise ValueError(f"sample at t={t!r} has no finite value for {bad or 't'}")
        if self._t_last is not None and t == self._t_last:
            raise ValueError(f"timestamps must increase; got {t!r} twice")
        if self._t_last is not None and t < self._t_last:
            was = self._t_last
            self.reset()
            self._t_last = t
            self.samples = 1
            self._detect(t, values)
            return MonitorStatus(OK, f"time went back from {was:.3f} s to {t:.3f} s: "
                                 "monitor reset, waiting for the bump", None, reset=True)
        self._t_last = t
        self.samples += 1
        if self.arrival is None and not self._detect(t, values):
            return MonitorStatus(OK, "waiting for the bump", None)
        if not self._aligned:
            self._pending.append((t, dict(values)))
            if t - self._pending[0][0] < self.align_time:
                return MonitorStatus(OK, "bump detected; aligning the model", self.arrival)
            self._align()
            resolved = [(tp, self._residual(tp, vp)) for tp, vp in self._pending]
            self._pending = []
        else:
            resolved = [(t, self._residual(t, values))]
        status = self._status(resolved[-1][1])
        status.resolved = resolved
        return status

    def _align(self):
        ts = np.array([p[0] for p in self._pending])
        ys = {k: np.array([p[1][k] for p in self._pending]) - self._offset[k]
              for k in self._channels}

        def best(shifts):
            cost = np.zeros_like(shifts)
            for k in self._channels:
                model = np.interp(ts[None, :] - shifts[:, None], self.prediction.tau,
                                  self.prediction.channels[k])
                cost += np.sum(((ys[k] - model) / self.noise_std[k]) ** 2, axis=1)
            return float(shifts[np.argmin(cost)])

        # Coarse (2.5 ms) then fine (0.1 ms): the accelerometer jumps where the road's
        # curvature does, so a millisecond of misalignment is a visible residual.
        coarse = best(self.arrival + np.linspace(-0.25, 0.25, 201))
        self.arrival = best(coarse + np.linspace(-0.0025, 0.0025, 51))
        self._aligned = True

    def _residual(self, t, values) -> dict[str, float]:
        tau = t - self.arrival
        model = self.prediction.at(tau)
        rv = np.array([(values[k] - self._offset[k] - model[k]) / self.noise_std[k]
                       for k in self._channels])
        self._recent.append(rv)
        if self._names:
            S = np.empty((len(self._sig), len(self._channels)))
            for i, sig in enumerate(self._sig):
                at = sig.at(tau)
                for j, k in enumerate(self._channels):
                    rest = sig.channels[k][0] if self.remove_bias else 0.0
                    S[i, j] = (at[k] - rest) / self.noise_std[k]
            self._G += S @ S.T
            self._b += S @ rv
        self._rr += float(rv @ rv)
        self._n_values += rv.size
        return dict(zip(self._channels, rv.tolist(), strict=True))

    def _detect(self, t, values) -> bool:
        """Threshold detection of the bump arrival against the pre-bump baseline."""
        if all(len(b) >= self.baseline_samples for b in self._baseline.values()):
            base = {k: float(np.mean(b)) for k, b in self._baseline.items()}
            if any(abs(values[k] - base[k]) > self.detect_sigma * self.noise_std[k]
                   for k in base):
                self.arrival = t - self._latency
                if self.remove_bias:
                    self._offset = {k: base[k] - self.prediction.channels[k][0] for k in base}
                return True
        for k, b in self._baseline.items():
            b.append(values[k])
            del b[:-50]
        return False

    def _fit(self, idx, nonneg_last: bool = False):
        """Least-squares amplitudes of signatures ``idx`` and the residual sum of squares."""
        if not idx:
            return np.zeros(0), self._rr
        G = self._G[np.ix_(idx, idx)]
        b = self._b[idx]
        x = np.linalg.lstsq(G + 1e-9 * np.trace(G) / len(idx) * np.eye(len(idx)), b,
                            rcond=None)[0]
        if nonneg_last and x[-1] < 0:  # one bound: the optimum then lies on it
            x0, rss0 = self._fit(idx[:-1])
            return np.append(x0, 0.0), rss0
        return x, self._rr - float(b @ x)

    def match(self) -> dict:
        """Explain the residual so far: parameter mismatch first, then each effect on top.

        Returns a dict with ``parameters`` (name -> fitted amplitude, in units of the
        signature's step), ``parameter_reduction`` (drop of the residual sum of squares,
        in noise variances), ``effects`` (name -> further drop when the effect is added
        with a non-negative amplitude), ``amplitudes`` (name -> that amplitude, in units
        of the reference magnitude) and ``suspect`` (the effect with the largest drop if
        it is significant at ``alpha``, else None).
        """
        p_idx = list(range(len(self.parameters)))
        xp, rss_p = self._fit(p_idx)
        effects, amps = {}, {}
        for j, name in enumerate(self.signatures, start=len(p_idx)):
            x, rss = self._fit(p_idx + [j], nonneg_last=True)
            effects[name] = max(rss_p - rss, 0.0)
            amps[name] = float(x[-1])
        # What the recalibrated model leaves beyond noise (the residual's expected sum of
        # squares is one noise variance per value not used up by the fit).
        excess = rss_p - (self._n_values - len(p_idx))
        share = {k: v / excess if excess > 0 else 0.0 for k, v in effects.items()}
        suspect = max(effects, key=effects.get) if effects else None
        if suspect is not None and (effects[suspect] <= self._effect_limit
                                    or share[suspect] < self.min_share):
            suspect = None
        return {"parameters": dict(zip(self.parameters, xp.tolist(), strict=True)),
                "parameter_reduction": self._rr - rss_p, "effects": effects, "share": share,
                "amplitudes": amps, "suspect": suspect}

    def _status(self, r):
        R = np.array(self._recent)
        chi2 = float(np.mean(R**2))
        lag1 = float(np.sum(R[1:] * R[:-1]) / max(np.sum(R**2), 1e-12)) if len(R) >= 3 else 0.0
        white = abs(lag1) < self._white_limit
        full = len(R) == self.window
        bad = full and (chi2 > self._chi2_limit or not white)
        suspect, scores = None, {}
        if bad:
            m = self.last_match = self.match()
            suspect, scores = m["suspect"], m["effects"]
            why = (f"residual mean square {chi2:.1f} x noise (limit {self._chi2_limit:.2f})"
                   if chi2 > self._chi2_limit else
                   f"residual is not white (lag-1 correlation {lag1:.2f})")
            msg = f"model disagrees with the measurement: {why}"
            if suspect:
                msg += (f"; leading suspect: {suspect} (x{m['amplitudes'][suspect]:.2g} of its "
                        f"reference size, explains {scores[suspect]:.0f} of "
                        f"{self._rr:.0f} noise variances)")
            elif self.parameters and m["parameter_reduction"] > self._param_limit:
                msg += "; no effect beyond a parameter mismatch: recalibrate (" + ", ".join(
                    f"{k} {v:+.2g} steps" for k, v in m["parameters"].items()) + ")"
            else:
                msg += "; no candidate explains it" if self._names else ""
        else:
            msg = "residual consistent with sensor noise"
        return MonitorStatus(WARN if bad else OK, msg, self.arrival, dict(r), chi2, suspect,
                             {k: float(v) for k, v in scores.items()})


CHANNELS = ("gyro_y", "accel_z")


def predict_channels(params, road, speed, *, mount=None, effects=(), rate: float = 200.0,
                     duration: float | None = None) -> Prediction:
    """Model gyro y and accelerometer z vs time since the front tyre meets the road feature."""
    from halfcar.sim.effects_sim import observe, simulate_effects
    from halfcar.sim.solver import LEAD_TIME

    feats = road.features
    if not feats:
        raise ValueError("the residual monitor needs a road with a discrete feature (a bump)")
    r = simulate_effects(params, road, speed, effects, rate=rate, duration=duration,
                         x0=feats[0][0] - LEAD_TIME * speed)
    obs = observe(r, r.t, effects, mount)
    return Prediction(r.t - LEAD_TIME, {"gyro_y": obs["gyro"][:, 1],
                                        "accel_z": obs["accel"][:, 2]})


def effect_signatures(params, road, speed, effects, *, mount=None, rate: float = 200.0,
                      base_effects=(), base: Prediction | None = None):
    """Per effect: the change its presence makes to the predicted channels (on top of the
    ``base_effects`` already in the model; ``base``: their prediction, when known)."""
    base_effects = list(base_effects)
    if base is None:
        base = predict_channels(params, road, speed, mount=mount, effects=base_effects,
                                rate=rate)
    out = {}
    for eff in effects:
        with_eff = predict_channels(params, road, speed, mount=mount,
                                    effects=[*base_effects, eff], rate=rate,
                                    duration=float(base.tau[-1] - base.tau[0]))
        n = min(len(base.tau), len(with_eff.tau))
        out[eff.name] = Prediction(base.tau[:n], {k: with_eff.channels[k][:n] - v[:n]
                                                  for k, v in base.channels.items()})
    return out


def parameter_signatures(params, road, speed, names=("kfs", "krs", "bf", "br"), *,
                         step: float = 0.1, mount=None, rate: float = 200.0, effects=(),
                         base: Prediction | None = None):
    """Per vehicle parameter: the change a relative ``step`` of it makes to the prediction.

    Central differences (``+-step``), so the signature is the linear sensitivity
    times ``step``; :class:`ResidualMonitor` fits it with either sign.
    """
    if not (np.isfinite(step) and 0 < step < 1):
        raise ValueError(f"parameter step must be in (0, 1); got {step!r}")
    if base is None:  # the prediction at params (given by model_monitor, which has it)
        base = predict_channels(params, road, speed, mount=mount, effects=effects, rate=rate)
    out = {}
    for name in names:
        if not hasattr(params, name):
            raise ValueError(f"unknown vehicle parameter {name!r}")
        v = float(getattr(params, name))
        if v == 0:
            raise ValueError(f"vehicle parameter {name} is 0; a relative step is undefined")
        dur = float(base.tau[-1] - base.tau[0])
        hi, lo = (predict_channels(params.replace(**{name: v * (1 + sgn * step)}), road, speed,
                                   mount=mount, effects=effects, rate=rate, duration=dur)
                  for sgn in (1, -1))
        n = min(len(base.tau), len(hi.tau), len(lo.tau))
        out[name] = Prediction(base.tau[:n], {k: 0.5 * (hi.channels[k][:n] - lo.channels[k][:n])
                                              for k in base.channels})
    return out


def model_monitor(vehicle, road, speed, noise_std: dict, *, effects=(), mount=None,
                  candidates=(), mismatch_parameters=(), step: float = 0.1,
                  rate: float = 500.0, **options) -> ResidualMonitor:
    """The residual monitor of one model: its prediction, the candidates' and the mismatch
    parameters' signatures (all on top of the ``effects`` already in the model).

    The one place a monitor is built, for :func:`monitor_for` (an experiment) and the
    residual-monitor node (ROS parameters). ``candidates`` are effect instances or names;
    an effect already in the model is not a candidate (it is in the base prediction).
    """
    from halfcar.effects import get_effect

    effects = list(effects)
    inside = {e.name for e in effects}
    cands = [c for c in (get_effect(c) if isinstance(c, str) else c for c in candidates)
             if c.name not in inside]
    missing = [c for c in CHANNELS if c not in noise_std]
    if missing:
        raise ValueError(f"no noise std for {missing}")
    pred = predict_channels(vehicle, road, speed, mount=mount, effects=effects, rate=rate)
    sigs = (effect_signatures(vehicle, road, speed, cands, mount=mount, rate=rate,
                              base_effects=effects, base=pred) if cands else {})
    pars = (parameter_signatures(vehicle, road, speed, tuple(mismatch_parameters),
                                 step=step, mount=mount, rate=rate, effects=effects, base=pred)
            if mismatch_parameters else {})
    return ResidualMonitor(pred, {c: float(noise_std[c]) for c in CHANNELS}, signatures=sigs,
                           parameters=pars, **options)


def monitor_for(experiment, *, candidates=(), mismatch_parameters=(), step: float = 0.1,
                noise_std: dict | None = None, rate: float = 500.0, drive: int = 0,
                **options) -> ResidualMonitor:
    """The residual monitor of an experiment's model, for the drives that come after it.

    The calibrated experiment (:class:`halfcar.loop.experiment.Experiment`, e.g. a fit's
    ``result.experiment`` or a lab step's) gives the vehicle, the road, the effects in the
    model, the IMU mount, the speed (drive ``drive``'s effective speed) and the noise per
    channel (its fitted noise; ``noise_std`` overrides it). ``candidates`` are effect
    instances or names the monitor may name; ``mismatch_parameters`` the vehicle parameters
    whose relative ``step`` it fits first; ``options`` go to :class:`ResidualMonitor`.
    The experiment is not altered (it is immutable; the monitor keeps copies).
    """
    exp = experiment
    noise = dict(exp.noise[drive]) if exp.noise else {}
    noise.update(noise_std or {})
    missing = [c for c in CHANNELS if c not in noise]
    if missing:
        raise ValueError(f"monitor_for: no noise std for {missing}: the experiment has none "
                         "(calibrate it first, or give noise_std)")
    return model_monitor(exp.vehicle, exp.road, exp.effective_speed(drive), noise,
                         effects=exp.effects, mount=exp.mount, candidates=candidates,
                         mismatch_parameters=mismatch_parameters, step=step, rate=rate,
                         **options)
