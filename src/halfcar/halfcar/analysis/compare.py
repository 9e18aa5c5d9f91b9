"""Model vs measurement on one time base: fit %, peak and phase errors, residual analysis.

Definitions follow MATLAB's System Identification Toolbox where it has one:

* fit % (``compare``): ``100 (1 - ||y - yhat|| / ||y - mean(y)||)`` per channel;
* residual analysis (``resid``): autocorrelation of the residual with a 99 %
  confidence band ``+-2.58 / sqrt(N)`` (a white residual stays inside) and its
  cross-correlation with the input (here the road height under the front
  tyre) with the same band.

On top: errors per phase of a bump crossing (approach, front-axle event,
rear-axle event, free decay, from the bump arrival time, speed and
wheelbase), the residual spectrum (Welch), the noise-limited fit % a perfect
model would reach, and a plain-language summary generated from those numbers.

The model is aligned to the data first (bump arrival time, biases, speed
scale) by a nuisance-only :func:`halfcar.calibration.fit.calibrate`, unless nuisance
values are given.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.signal

from halfcar.calibration.alignment import T_REF, needs_full_lead, predict_channels, simulate_aligned
from halfcar.calibration.fit import calibrate
from halfcar.calibration.measured_drive import Drive, drive_effects, noise_limited_fit_percent
from halfcar.roads.profiles import Road
from halfcar.sim.imu import ImuMount
from halfcar.vehicle.model import modes
from halfcar.vehicle.params import VehicleParams

#: Two-sided 99 % normal quantile used for the correlation bands (MATLAB resid).
Z99 = 2.58
CHANNEL_UNITS = {"accel_x": "m/s^2", "accel_z": "m/s^2", "gyro_y": "rad/s", "pitch": "rad",
                 "vertical_acceleration": "m/s^2"}
CHANNEL_LABELS = {"accel_x": "accel x", "accel_z": "accel z", "gyro_y": "gyro y",
                  "pitch": "pitch", "vertical_acceleration": "vertical acceleration"}
PHASES = ("approach", "front-axle event", "rear-axle event", "free decay")
_DOF_NAMES = ("front wheel hop", "rear wheel hop", "body heave", "body pitch")


def fit_percent(y, yhat) -> float:
    """MATLAB ``compare`` fit: ``100 (1 - ||y - yhat|| / ||y - mean(y)||)``."""
    y, yhat = np.asarray(y, float), np.asarray(yhat, float)
    den = np.linalg.norm(y - y.mean())
    if den == 0:
        return float("nan")
    return float(100.0 * (1.0 - np.linalg.norm(y - yhat) / den))


def autocorrelation(e, maxlag: int):
    """Normalised autocorrelation ``r(k), k = 0..maxlag`` (biased estimator, as resid)."""
    e = np.asarray(e, float) - np.mean(e)
    n = e.size
    den = e @ e
    r = np.array([(e[:n - k] @ e[k:]) / den if den > 0 else 0.0 for k in range(maxlag + 1)])
    return np.arange(maxlag + 1), r


def ljung_box_pvalue(e, lags: int) -> float:
    """Ljung-Box p-value of the residual ``e`` over ``lags`` lags (no model degrees of freedom).

    ``Q = n (n + 2) sum_{k=1..lags} r(k)^2 / (n - k)`` with the biased autocorrelation of the
    demeaned series, against chi-square with ``lags`` degrees of freedom. The same operations,
    in the same order, as statsmodels' ``acorr_ljungbox(e, lags=[lags])`` (the reference in
    tests/test_compare.py, equal to the bit): computed here because importing statsmodels
    (and pandas with it) costs a ``compare`` or ``diagnose`` process ~0.8 s of CPU.
    """
    from scipy import stats  # loaded with scipy.signal already

    x = np.asarray(e, dtype=float)
    n = x.shape[0]
    xo = x - x.mean()
    acov = np.correlate(xo, xo, "full")[n - 1: n + lags] / n
    r = acov / acov[0]
    # a running sum, as statsmodels sums it (np.sum's pairwise order differs in the last bit)
    q = n * (n + 2) * np.cumsum(r[1:] ** 2 / (n - np.arange(1, lags + 1)))[-1]
    return float(stats.chi2.sf(q, lags))


def cross_correlation(e, u, maxlag: int):
    """Normalised cross-correlation ``r_eu(k) = sum e(t) u(t - k)``, ``k = -maxlag..maxlag``.

    Positive ``k``: the residual follows the input by ``k`` samples.
    """
    e = np.asarray(e, float) - np.mean(e)
    u = np.asarray(u, float) - np.mean(u)
    n = e.size
    den = math.sqrt((e @ e) * (u @ u))
    lags = np.arange(-maxlag, maxlag + 1)
    r = np.zeros(lags.size)
    if den > 0:
        for i, k in enumerate(lags):
            r[i] = (e[k:] @ u[:n - k] if k >= 0 else e[:n + k] @ u[-k:]) / den
    return lags, r


def phase_windows(t_bump: float, speed: float, wheelbase: float, bump_length: float,
                  body_period: float, t_end: float) -> dict:
    """``name -> (start, end)`` of the four phases of a bump crossing (s).

    The front-axle event runs from the front tyre meeting the bump until the
    rear tyre does (``wheelbase / speed`` later); the rear-axle event until one
    body period after the rear tyre has left the bump; free decay after that.
    """
    t_rear = t_bump + wheelbase / speed
    t_rear_end = t_rear + bump_length / speed + body_period
    return {"approach": (-math.inf, t_bump), "front-axle event": (t_bump, t_rear),
            "rear-axle event": (t_rear, t_rear_end), "free decay": (t_rear_end, math.inf),
            "_end": t_end}


def mode_table(vehicle: VehicleParams) -> list[dict]:
    """The model's modes: damped frequency (Hz), damping ratio and what moves most.

    An overdamped mode (damping ratio >= 1) does not oscillate: ``damped_hz`` is 0,
    ``overdamped`` is True and ``decay_time_s`` (the slowest root's time constant,
    as for every mode) says how long it takes to die out.
    """
    m = modes(vehicle)
    masses = np.array([float(vehicle.m1), float(vehicle.m2), float(vehicle.m3),
                       float(vehicle.I3)])
    out = []
    for i in range(4):
        shape = m.shapes[0][:, i] * np.sqrt(masses)  # share of modal kinetic energy
        zeta = float(m.damping_ratio[0, i])
        wn = 2 * math.pi * float(m.natural_hz[0, i])
        slow = wn * (zeta - math.sqrt(max(zeta * zeta - 1.0, 0.0)))  # slowest root's rate
        out.append({"name": _DOF_NAMES[int(np.argmax(np.abs(shape)))],
                    "damped_hz": float(m.damped_hz[0, i]),
                    "undamped_hz": float(m.undamped_hz[0, i]),
                    "damping_ratio": zeta,
                    "overdamped": bool(m.damped_hz[0, i] <= 0.0),
                    "decay_time_s": float(1.0 / slow) if slow > 0 else float("inf")})
    return out


def response_time(mode: dict, cap: float = 10.0) -> float:
    """How long one mode's free response lasts (s): its damped period when it oscillates,
    else (overdamped) four time constants of its slowest root; at most ``cap``."""
    if mode["damped_hz"] > 0:
        return min(1.0 / mode["damped_hz"], cap)
    return min(4.0 * mode["decay_time_s"], cap)


@dataclass
class CompareResult:
    """Everything :func:`compare` measured; ``to_dict`` is JSON-able."""

    t: np.ndarray
    measured: dict
    model: dict
    road_input: np.ndarray
    channels: dict  # channel -> metrics
    phases: dict  # phase -> (start, end) + per-channel stats
    whiteness: dict
    modes: list
    nuisance: dict
    summary: list
    noise: dict
    rate: float
    extra: dict = field(default_factory=dict)
    fine: tuple | None = None  # (t, channels) of the model on a 10x finer grid, for plots
    #: :func:`compare_trust`: how far the numbers can be believed
    trust: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """The comparison as plain data: channels, phases, whiteness, modes, nuisance, noise,
        trust.
        """
        return {"channels": self.channels, "phases": self.phases, "whiteness": self.whiteness,
                "modes": self.modes, "nuisance": self.nuisance, "noise_std": self.noise,
                "rate_hz": self.rate, "summary": list(self.summary), "trust": self.trust,
                **self.extra}


def compare(drive: Drive, vehicle: VehicleParams, road: Road, *, effects=(),
            mount: ImuMount | None = None, nuisance: dict | None = None,
            nuisance_terms=("t_bump", "accel_bias", "gyro_bias", "speed_scale"),
            maxlag: int | None = None, sensor=None) -> CompareResult:
    """Compare a model (vehicle + effects) with one measured drive.

    Parameters
    ----------
    drive : the measurement.
    vehicle, road, effects, mount : the model.
    nuisance : alignment values (``t_bump``, biases, ``speed_scale``); when None
        they are fitted (model parameters stay fixed).
    maxlag : lags of the residual correlations (default ``min(25, N // 4)``).
    sensor : the IMU's signal chain (:class:`halfcar.sim.sensor_chain.SensorChain`; default ideal).
        A ``sensor_cutoff`` in ``nuisance`` (fitted by diagnose) overrides its cutoff.
    """
    mount = mount or ImuMount()
    effects = drive_effects(drive, effects)  # a measured speed drives the model (as in the fit)
    at_bound = []
    if nuisance is None:
        res = calibrate(drive, vehicle, road, [], effects=effects, nuisance=nuisance_terms,
                        mount=mount, reweight=False, sensor=sensor)
        nuisance = res.nuisance[0]
        at_bound = res.trust()["at_bound"]  # e.g. a fitted sensor cutoff on its 2 Hz floor
        road = res.road if res.road is not None else road  # an unknown road: its fitted shape
    nuisance = dict(nuisance)
    speed = drive.speed * nuisance.get("speed_scale", 1.0)
    # an effect acting before the bump: the simulation starts with the recording (as the fit's)
    from halfcar.calibration.alignment import SIM_RATE, full_lead_t_ref, require_simulation

    t_ref = (full_lead_t_ref(nuisance["t_bump"] - drive.t[0], SIM_RATE)
             if needs_full_lead(effects) else T_REF)
    duration = max(drive.t[-1] - nuisance["t_bump"] + t_ref + 0.1, t_ref + 1.0)
    from halfcar.common.budget import array_bytes, require

    require_simulation(duration, SIM_RATE, 1, f"compare of drive {drive.name!r}")
    require(array_bytes(drive.t.size, 10 * 4 * len(drive.channels) + 40),
            f"compare of drive {drive.name!r} ({drive.t.size} samples)")
    resp = simulate_aligned(vehicle, road, [speed], duration, effects, t_ref=t_ref)[0]
    chans = list(drive.channels)
    model = predict_channels(resp, drive.t, nuisance, chans, effects, mount, t_ref, sensor)
    t_fine = np.linspace(drive.t[0], drive.t[-1], 10 * drive.t.size)
    model_fine = predict_channels(resp, t_fine, nuisance, chans, effects, mount, t_ref, sensor)
    tau = drive.t - nuisance["t_bump"] + t_ref
    u_front = np.interp(tau, resp.t, resp.u[0, :, 0])
    n = drive.t.size
    rate = float(1.0 / np.median(np.diff(drive.t)))
    maxlag = maxlag or max(1, min(25, n // 4))
    band = Z99 / math.sqrt(n)

    mt = mode_table(vehicle)
    body = [m for m in mt if m["name"].startswith("body")]
    body_period = max(response_time(m) for m in body) if body else 1.0
    feats = road.features
    bump_len = (feats[0][1] - feats[0][0]) if feats else 0.0
    L = float(np.asarray(vehicle.wheelbase))
    win = phase_windows(nuisance["t_bump"], speed, L, bump_len, body_period, drive.t[-1])
    win.pop("_end")
    masks = {p: (drive.t >= a) & (drive.t < b) for p, (a, b) in win.items()}
    sigma = quiet_noise_std(drive, model, masks["approach"] | masks["free decay"])

    channels, phases = {}, {p: {"start_s": _finite(a), "end_s": _finite(b),
                                "n_samples": int(masks[p].sum()), "channels": {}}
                            for p, (a, b) in win.items()}
    total_sq = 0.0
    lb_lags = min(20, max(1, n // 5))
    for c in chans:
        y, yh = drive.channels[c], model[c]
        e = y - yh
        w = e / sigma[c]
        total_sq += float(w @ w)
        rest = masks["approach"]
        y0 = float(np.median(y[rest])) if rest.sum() >= 3 else float(np.median(y))
        yh0 = float(np.median(yh[rest])) if rest.sum() >= 3 else float(np.median(yh))
        i_pk = int(np.argmax(np.abs(y - y0)))
        ih_pk = int(np.argmax(np.abs(yh - yh0)))
        pk_meas, pk_model = float(y[i_pk] - y0), float(yh[ih_pk] - yh0)
        i_err = int(np.argmax(np.abs(e)))
        lags, ac = autocorrelation(e, maxlag)
        xl, xc = cross_correlation(e, u_front, maxlag)
        f, pxx = scipy.signal.welch(e - e.mean(), fs=rate, nperseg=min(n, 64))
        k = 1 + int(np.argmax(pxx[1:])) if pxx.size > 1 else 0
        lb_p = ljung_box_pvalue(e - e.mean(), lb_lags)
        channels[c] = {
            "unit": CHANNEL_UNITS.get(c, ""),
            "fit_percent": fit_percent(y, yh),
            "noise_limited_fit_percent": noise_limited_fit_percent(y, sigma[c]),
            "rmse": float(np.sqrt(np.mean(e ** 2))), "noise_std": sigma[c],
            "peak_measured": pk_meas, "peak_model": pk_model,
            "peak_error": pk_model - pk_meas,
            "peak_error_percent": peak_error_percent(pk_model, pk_meas),
            "t_peak_measured": float(drive.t[i_pk]), "t_peak_model": float(drive.t[ih_pk]),
            "max_abs_error": float(abs(e[i_err])), "t_max_abs_error": float(drive.t[i_err]),
            "phase_of_max_error": _phase_at(drive.t[i_err], win),
            "autocorrelation": {"lags": lags.tolist(), "r": ac.tolist(), "band": band,
                                "n_outside": int(np.sum(np.abs(ac[1:]) > band)),
                                "n_lags": int(maxlag)},
            "cross_correlation_road": {"lags": xl.tolist(), "r": xc.tolist(), "band": band,
                                       "n_outside": int(np.sum(np.abs(xc) > band)),
                                       "max_abs": float(np.max(np.abs(xc))),
                                       "lag_of_max": int(xl[int(np.argmax(np.abs(xc)))])},
            "ljung_box": {"lags": lb_lags, "p_value": lb_p},
            "spectrum": {"f_hz": f.tolist(), "psd": pxx.tolist(),
                         "peak_hz": float(f[k]) if pxx.size > 1 else None,
                         "peak_to_median": float(pxx[k] / max(np.median(pxx[1:]), 1e-300))
                         if pxx.size > 1 else None},
        }
        for p, m in masks.items():
            em = e[m]
            sq = float(np.sum((em / sigma[c]) ** 2))
            phases[p]["channels"][c] = {
                "rmse": float(np.sqrt(np.mean(em ** 2))) if em.size else None,
                "ms_over_noise": float(np.mean((em / sigma[c]) ** 2)) if em.size else None,
                "sq_error": sq,
                "measured_energy": float(np.sum((y[m] - y0) ** 2)),
                "model_energy": float(np.sum((yh[m] - yh0) ** 2)),
            }
    for p in phases:
        sq = sum(v["sq_error"] for v in phases[p]["channels"].values())
        phases[p]["error_share"] = sq / total_sq if total_sq > 0 else 0.0
        phases[p]["sample_share"] = phases[p]["n_samples"] / n
    alpha = 0.01 / len(chans)  # Bonferroni over channels
    white = {c: channels[c]["ljung_box"]["p_value"] > alpha for c in chans}
    whiteness = {"alpha": alpha, "white": all(white.values()), "per_channel": white,
                 "test": f"Ljung-Box over {lb_lags} lags, p > {alpha:.4f} (1 % / channels)"}
    result = CompareResult(t=drive.t, measured=dict(drive.channels), model=model,
                           road_input=u_front, channels=channels, phases=phases,
                           whiteness=whiteness, modes=mt, nuisance=nuisance, summary=[],
                           noise=sigma, rate=rate)
    result.trust = compare_trust(channels, at_bound)
    result.fine = (t_fine, model_fine)
    # every silent repair of the input is said first (dropped NaN, sorted stamps, gaps)
    result.summary = [f"Input: {n}." for n in drive.input_notes()] + summarize(result)
    result.extra["input"] = dict(drive.input_report, gaps=drive.gaps())
    return result


def quiet_noise_std(drive: Drive, model: dict, candidates) -> dict:
    """Per-channel noise std from the samples where the model says the body is at rest.

    Std of the first differences of ``y - yhat`` / sqrt 2 (outliers beyond 5
    robust sigmas removed) over consecutive pairs of quiet samples: both in a
    candidate phase (approach, free decay) and the model moving by less than
    half a (rough) noise std between them, so neither the response nor a model
    error enters. Falls back to the robust whole-record estimate (which
    overestimates the noise when the response is large) when fewer than 8
    quiet pairs exist, and uses ``drive.noise`` when given.
    """
    out = {}
    base = drive.noise_std()
    for c, y in drive.channels.items():
        if drive.noise and c in drive.noise:
            out[c] = float(drive.noise[c])
            continue
        yh = model[c]
        pair = candidates[1:] & candidates[:-1] & (np.abs(np.diff(yh)) <= 0.5 * base[c])
        if pair.sum() < 8:
            out[c] = base[c]
            continue
        d = np.diff(y - yh)[pair]
        # std of the differences (efficient on few samples), outliers beyond 5 robust sigmas out
        mad = 1.4826 * np.median(np.abs(d - np.median(d)))
        d = d[np.abs(d - np.median(d)) <= 5 * mad] if mad > 0 else d
        out[c] = float(max(np.sqrt(np.mean((d - d.mean()) ** 2)) / math.sqrt(2), 1e-12))
    return out


def _finite(x):
    return float(x) if math.isfinite(x) else None


def _phase_at(t, win):
    for p, (a, b) in win.items():
        if a <= t < b:
            return p
    return "free decay"


def peak_error_percent(model: float, measured: float) -> float | None:
    """Error of the model's peak *magnitude*, % of the measured one (None: no measured peak).

    Positive: the model's peak is larger than the measured one, negative: smaller, for a
    negative peak (a pothole, a rebound) as for a positive one.
    """
    if not measured:
        return None
    return float(100 * (abs(model) - abs(measured)) / abs(measured))


def peak_sentence(label: str, unit: str, model: float, measured: float) -> str:
    """One plain sentence comparing the model's peak with the measured one (signed values)."""
    nums = f"model {model:+.3g} vs measured {measured:+.3g} {unit}".rstrip()
    if model * measured < 0:
        return f"The model's {label} peak has the opposite sign of the measured one ({nums})."
    pe = peak_error_percent(model, measured)
    word, size = ("overestimates", "larger") if pe > 0 else ("underestimates", "smaller")
    return f"The model {word} the {label} peak ({nums}: {abs(pe):.0f} % {size} in magnitude)."


def _unexplained(fit, limit) -> bool:
    from halfcar.calibration.fit import unexplained

    return unexplained(fit, limit)


def compare_trust(channels: dict, at_bound=()) -> dict:
    """``{"level", "statement", "low_fit", "at_bound"}``: low when a channel's fit % is
    below :data:`halfcar.calibration.fit.LOW_FIT_PERCENT` though the noise would allow more
    (:func:`halfcar.calibration.fit.unexplained`) or an alignment term sits on its bound."""
    from halfcar.calibration.fit import LOW_FIT_PERCENT, NOISE_MARGIN

    low = {c: float(m["fit_percent"]) for c, m in channels.items()
           if _unexplained(m["fit_percent"], m["noise_limited_fit_percent"])}
    parts = []
    if low:
        parts.append("the model explains little of this drive (fit % " + ", ".join(
            f"{CHANNEL_LABELS.get(c, c)} {f:.0f} (noise limit "
            f"{channels[c]['noise_limited_fit_percent']:.0f})" for c, f in low.items())
            + f"; < {LOW_FIT_PERCENT:.0f} and more than {NOISE_MARGIN:.0f} below what the "
            "noise allows): its peak and phase errors say little")
    for b in at_bound:
        parts.append(f"{b['name']} = {b['value']:.4g} {b['unit']} sits on its {b['side']} "
                     "bound: the drive does not determine it")
    statement = "LOW TRUST: " + "; ".join(parts) + "." if parts else ""
    return {"level": "low" if parts else "ok", "statement": statement, "low_fit": low,
            "at_bound": list(at_bound)}


def summarize(r: CompareResult) -> list[str]:
    """Plain-language statements about where the model fails, generated from the numbers."""
    out = []
    fits = ", ".join(f"{CHANNEL_LABELS.get(c, c)} {m['fit_percent']:.1f} % "
                     f"(noise limit {m['noise_limited_fit_percent']:.1f} %)"
                     for c, m in r.channels.items())
    out.append(f"Fit: {fits}.")
    if r.whiteness["white"]:
        out.append("The residual looks like white noise (Ljung-Box passes on every channel): "
                   "the model explains the data to the noise level.")
    else:
        bad = [c for c, ok in r.whiteness["per_channel"].items() if not ok]
        worst = max(bad, key=lambda c: r.channels[c]["autocorrelation"]["n_outside"])
        a = r.channels[worst]["autocorrelation"]
        names = ", ".join(CHANNEL_LABELS.get(c, c) for c in bad)
        out.append(f"The residual is not white on {names}"
                   f" ({CHANNEL_LABELS.get(worst, worst)}: autocorrelation leaves the 99 % band "
                   f"at {a['n_outside']} of {a['n_lags']} lags): the model misses structure.")
    if not r.whiteness["white"]:
        ph = max((p for p in r.phases if r.phases[p]["n_samples"]),
                 key=lambda p: r.phases[p]["error_share"])
        P = r.phases[ph]
        out.append(f"Largest error in the {ph}: {100 * P['error_share']:.0f} % of the squared "
                   f"error in {100 * P['sample_share']:.0f} % of the samples.")
        decay = r.phases["free decay"]
        if decay["n_samples"] >= 5:
            me = sum(v["measured_energy"] for v in decay["channels"].values())
            mo = sum(v["model_energy"] for v in decay["channels"].values())
            noise_e = sum(r.noise[c] ** 2 * decay["n_samples"] for c in decay["channels"])
            if mo > 1.5 * me and mo > 3 * noise_e:
                out.append(f"The model rings too long after the rear-axle event (free-decay "
                           f"energy {mo / max(me, 1e-300):.1f}x the measured).")
            elif me > 1.5 * mo and me > 3 * noise_e:
                out.append(f"The measurement keeps ringing after the rear-axle event where the "
                           f"model has decayed (measured free-decay energy "
                           f"{me / max(mo, 1e-300):.1f}x the model's).")
        for c, m in r.channels.items():
            pe = m["peak_error_percent"]
            if (pe is not None and abs(pe) > 10 and abs(m["peak_error"]) > 3 * m["noise_std"]
                    and m["noise_limited_fit_percent"] > 50):
                out.append(peak_sentence(CHANNEL_LABELS.get(c, c), m["unit"], m["peak_model"],
                                         m["peak_measured"]))
        worst = max(r.channels, key=lambda c: r.channels[c]["spectrum"]["peak_to_median"] or 0)
        sp = r.channels[worst]["spectrum"]
        if sp["peak_hz"] is not None and (sp["peak_to_median"] or 0) > 5:
            f0 = sp["peak_hz"]
            osc = [m for m in r.modes if not m.get("overdamped")] or r.modes
            near = min(osc, key=lambda m: abs(m["damped_hz"] - f0))
            nyq = r.rate / 2
            rel = ""
            if abs(near["damped_hz"] - f0) < max(0.25 * f0, 0.2):
                rel = (f", close to the model's {near['name']} mode "
                       f"({near['damped_hz']:.2f} Hz, damping ratio {near['damping_ratio']:.2f})")
            out.append(f"Residual peak near {f0:.2f} Hz on {CHANNEL_LABELS.get(worst, worst)}"
                       f"{rel}; Nyquist is {nyq:.1f} Hz.")
        xs = {c: m["cross_correlation_road"] for c, m in r.channels.items()}
        cx = max(xs, key=lambda c: xs[c]["max_abs"] / xs[c]["band"])
        if xs[cx]["max_abs"] > xs[cx]["band"]:
            out.append(f"The {CHANNEL_LABELS.get(cx, cx)} residual correlates with the road input "
                       f"(|r| = {xs[cx]['max_abs']:.2f} at lag {xs[cx]['lag_of_max']} samples, "
                       f"band {xs[cx]['band']:.2f}): part of the input path is not modelled.")
    if r.trust.get("statement"):
        out.append(r.trust["statement"])
    return out


# -- report -----------------------------------------------------------------------------

def plot_report(r: CompareResult, out_dir, prefix: str = "compare") -> list[Path]:
    """Overlay, residual-correlation and spectrum plots (PNG); returns the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    chans = list(r.channels)
    paths = []
    colors = {"approach": "#eeeeee", "front-axle event": "#ffe0b3", "rear-axle event": "#c9e4ff",
              "free decay": "#e3f5d9"}
    fig, axes = plt.subplots(len(chans), 1, sharex=True, figsize=(9, 2.4 * len(chans)),
                             squeeze=False)
    for ax, c in zip(axes[:, 0], chans, strict=True):
        for p, P in r.phases.items():
            a = P["start_s"] if P["start_s"] is not None else r.t[0]
            b = P["end_s"] if P["end_s"] is not None else r.t[-1]
            ax.axvspan(max(a, r.t[0]), min(b, r.t[-1]), color=colors[p], lw=0,
                       label=p if c == chans[0] else None)
        ax.plot(r.t, r.measured[c], ".", ms=3, color="k", label="measured" if c == chans[0]
                else None)
        tf, mf = r.fine if r.fine is not None else (r.t, r.model)
        ax.plot(tf, mf[c], "-", color="C3", lw=1.2, label="model" if c == chans[0] else None)
        ax.plot(r.t, r.model[c], ".", ms=2, color="C3")
        ax.set_ylabel(f"{CHANNEL_LABELS.get(c, c)} ({CHANNEL_UNITS.get(c, '')})")
        ax.set_title(f"{CHANNEL_LABELS.get(c, c)}: fit {r.channels[c]['fit_percent']:.1f} %",
                     fontsize=9)
    axes[-1, 0].set_xlabel("time (s, data clock)")
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.legend(loc="lower center", fontsize=7, ncol=6)
    p = out_dir / f"{prefix}_overlay.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)

    fig, axes = plt.subplots(len(chans), 2, figsize=(9, 2.2 * len(chans)), squeeze=False)
    for i, c in enumerate(chans):
        a = r.channels[c]["autocorrelation"]
        x = r.channels[c]["cross_correlation_road"]
        ax = axes[i, 0]
        ax.stem(a["lags"], a["r"], basefmt=" ")
        ax.axhspan(-a["band"], a["band"], color="C0", alpha=0.15)
        ax.set_ylabel(CHANNEL_LABELS.get(c, c))
        ax.set_title("residual autocorrelation (99 % band)" if i == 0 else "", fontsize=9)
        ax = axes[i, 1]
        ax.stem(x["lags"], x["r"], basefmt=" ")
        ax.axhspan(-x["band"], x["band"], color="C0", alpha=0.15)
        ax.set_title("cross-correlation with front road input" if i == 0 else "", fontsize=9)
    axes[-1, 0].set_xlabel("lag (samples)")
    axes[-1, 1].set_xlabel("lag (samples)")
    fig.tight_layout()
    p = out_dir / f"{prefix}_resid.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)

    fig, ax = plt.subplots(figsize=(8, 3.2))
    for c in chans:
        s = r.channels[c]["spectrum"]
        f = np.asarray(s["f_hz"])
        psd = np.asarray(s["psd"]) / r.noise[c] ** 2
        ax.semilogy(f, psd, label=CHANNEL_LABELS.get(c, c))
    for m in r.modes:
        if 0 < m["damped_hz"] < r.rate / 2:
            ax.axvline(m["damped_hz"], color="grey", ls=":", lw=1)
            ax.text(m["damped_hz"], ax.get_ylim()[1], m["name"], rotation=90, va="top",
                    fontsize=7)
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("residual PSD / noise variance (1/Hz)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    p = out_dir / f"{prefix}_spectrum.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths


def markdown_report(r: CompareResult, images=(), title="Model vs measurement") -> str:
    """The compare report as Markdown (tables of the numbers, summary first)."""
    lines = [f"# {title}", "", "## Summary", ""]
    lines += [f"- {s}" for s in r.summary]
    lines += ["", "## Per channel", "",
              "| channel | fit % | noise-limited fit % | RMSE | noise std | peak measured | "
              "peak model | peak error % | Ljung-Box p |", "|" + "---|" * 9]
    for c, m in r.channels.items():
        pe = m["peak_error_percent"]
        lines.append(f"| {CHANNEL_LABELS.get(c, c)} ({m['unit']}) | {m['fit_percent']:.1f} | "
                     f"{m['noise_limited_fit_percent']:.1f} | {m['rmse']:.3g} | "
                     f"{m['noise_std']:.3g} | {m['peak_measured']:+.3g} | {m['peak_model']:+.3g} "
                     f"| {'' if pe is None else f'{pe:+.1f}'} | {m['ljung_box']['p_value']:.3g} |")
    lines += ["", "## Errors per phase", "",
              "| phase | start (s) | end (s) | samples | share of squared error | "
              + " | ".join(f"MS/noise {CHANNEL_LABELS.get(c, c)}" for c in r.channels) + " |",
              "|" + "---|" * (5 + len(r.channels))]
    for p, P in r.phases.items():
        a = "" if P["start_s"] is None else f"{P['start_s']:.2f}"
        b = "" if P["end_s"] is None else f"{P['end_s']:.2f}"
        ms = " | ".join("" if P["channels"][c]["ms_over_noise"] is None
                        else f"{P['channels'][c]['ms_over_noise']:.2f}" for c in r.channels)
        lines.append(f"| {p} | {a} | {b} | {P['n_samples']} | {100 * P['error_share']:.1f} % | "
                     f"{ms} |")
    lines += ["", "## Model modes", "", "| mode | damped (Hz) | damping ratio |", "|---|---|---|"]
    lines += [f"| {m['name']} | "
              + ("overdamped" if m.get("overdamped") else f"{m['damped_hz']:.3f}")
              + f" | {m['damping_ratio']:.3f} |" for m in r.modes]
    lines += ["", "## Alignment (nuisance terms)", ""]
    lines += [f"- {k}: {v:.6g}" for k, v in r.nuisance.items()]
    lines += ["", f"Whiteness test: {r.whiteness['test']}.", ""]
    for img in images:
        lines += [f"![{Path(img).stem}]({Path(img).name})", ""]
    return "\n".join(lines)


def write_report(r: CompareResult, out_dir, *, title="Model vs measurement", extra=None,
                 prefix: str = "compare") -> dict:
    """Write PNGs, ``compare.json`` and ``compare.md`` into ``out_dir``; returns the paths."""
    out_dir = Path(out_dir)
    images = plot_report(r, out_dir, prefix)
    d = r.to_dict()
    if extra:
        d.update(extra)
    jp = out_dir / f"{prefix}.json"
    jp.write_text(json.dumps(d, indent=1, default=_json_default))
    mp = out_dir / f"{prefix}.md"
    mp.write_text(markdown_report(r, images, title))
    return {"json": jp, "markdown": mp, "images": images}


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")


__all__ = ["CompareResult", "autocorrelation", "compare", "compare_trust", "cross_correlation",
           "fit_percent", "markdown_report", "mode_table", "peak_error_percent", "peak_sentence",
           "phase_windows", "plot_report", "summarize", "write_report"]
