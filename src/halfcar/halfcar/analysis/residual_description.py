"""What a model leaves unexplained, in physical terms (issue 18, item 5).

When the library is not enough, the diagnosis says what the residual of its best model looks
like, with numbers and units (:func:`describe_residual`):

* **channel**: which measured channel holds the excess over the noise (vertical
  acceleration, pitch rate, longitudinal acceleration), as shares of the excess chi-square;
* **location**: the phase of the crossing (approach, front-axle event, rear-axle event, free
  decay) with the largest excess, the time of the residual's peak against the front and rear
  axle crossings (from the fitted bump arrival, speed and the wheelbase), and whether the
  model's suspension is compressing or rebounding where the excess is (the sign of its
  compression rate at the axle crossing nearest in time);
* **band**: the residual's spectral peak after the front axle meets the bump
  (``scipy.signal.periodogram``) and a second-order mode fitted to its free ringing after the
  rear axle has left the bump (a damped cosine, ``scipy.optimize.least_squares``): frequency
  and damping ratio, the share of that window's residual it explains, and whether it sits at
  one of the model's own modes (then that mode's stiffness or damping is off) or is an extra
  resonance (a mass on a mount, a compliant phone holder);
* **amplitude dependence**: the residual's axle forces (body heave and pitch residuals split
  by the axle geometry, :func:`halfcar.analysis.sparse_terms.axle_residual_forces`)
  regressed on the model's suspension rate and compression, with a hinge above half the
  largest of each: the damping above the knee as a fraction of that below (< 1: it falls at
  high rates, a digressive damper; > 1 progressive) and the stiffness beyond the knee in
  compression (> 1: it rises at large travel, a bump stop or a progressive spring).

Everything is computed on one drive and one fitted model; nothing here fits the vehicle.
"""

from __future__ import annotations

import math

import numpy as np

#: Plain names of the measured channels.
CHANNEL_NAMES = {"accel_z": "vertical acceleration", "gyro_y": "pitch rate",
                 "accel_x": "longitudinal acceleration"}
#: A fitted mode is said only when it explains at least this share of its window's residual.
MODE_MIN_SHARE = 0.5
#: The ringing a mode is fitted to: this long after the rear axle has left the bump (s; a
#: mode of 1 Hz at a damping ratio of 0.1 has decayed to 20 % by then).
MODE_WINDOW = 2.5
#: A fitted mode within this relative distance of a model mode is that mode, not an extra one.
MODE_MATCH = 0.2
#: A hinge's slope ratio beyond these bounds is an amplitude dependence worth saying
#: (damping 25 % lower, or 33 % higher, above the knee than below), when the regression
#: explains at least :data:`AMPLITUDE_MIN_R2` of the axle's residual force.
RATIO_LOW, RATIO_HIGH = 0.75, 1.33
AMPLITUDE_MIN_R2 = 0.2


def _residuals(drive, result):
    """Per channel: the raw residual (data - model) and the whitened one."""
    pred = result.predictions([drive])[0]
    noise = result.noise[0] if result.noise else drive.noise_std()
    raw = {c: np.asarray(drive.channels[c], float) - np.asarray(pred[c], float)
           for c in drive.channels}
    return raw, {c: raw[c] / noise[c] for c in raw}


def _crossings(drive, result, road) -> dict:
    """Times (s) the front and rear axles meet the road's first feature and leave its last."""
    nu = result.nuisance[0]
    speed = float(drive.speed * nu.get("speed_scale", 1.0))
    wheelbase = float(np.max(np.asarray(result.vehicle.wheelbase)))
    feats = road.features
    length = (feats[-1][1] - feats[0][0]) if feats else 0.0
    t0 = float(nu["t_bump"])
    return {"speed_m_s": speed, "wheelbase_m": wheelbase, "front_on_s": t0,
            "front_off_s": t0 + length / speed, "rear_on_s": t0 + wheelbase / speed,
            "rear_off_s": t0 + (wheelbase + length) / speed}


def _channel(white: dict) -> dict:
    excess = {c: float(w @ w) - w.size for c, w in white.items()}
    pos = {c: max(e, 0.0) for c, e in excess.items()}
    total = sum(pos.values()) or 1.0
    top = max(pos, key=pos.get)
    return {"channel": top, "name": CHANNEL_NAMES.get(top, top),
            "share": pos[top] / total, "excess_chi2": excess,
            "shares": {c: v / total for c, v in pos.items()}}


def _suspension(drive, result, road):
    """The model's suspension compression (m, + compressed) and its rate (m/s) per axle at the
    drive's times, or None when it cannot be simulated."""
    from halfcar.calibration.alignment import T_REF, simulate_aligned

    nu = result.nuisance[0]
    speed = float(drive.speed * nu.get("speed_scale", 1.0))
    t = drive.t
    try:
        resp = simulate_aligned(result.vehicle, road, [speed],
                                float(t[-1] - nu["t_bump"] + T_REF + 0.1),
                                list(result.effects))[0]
    except (ValueError, RuntimeError):
        return None
    tau = t - nu["t_bump"] + T_REF
    comp = -resp.travel[0]  # travel is + extended
    rate = np.gradient(comp, resp.t, axis=0)
    d = np.stack([np.interp(tau, resp.t, comp[:, i]) for i in range(2)], axis=1)
    v = np.stack([np.interp(tau, resp.t, rate[:, i]) for i in range(2)], axis=1)
    return d, v


def _location(drive, white, cross, phases, susp) -> dict:
    t = drive.t
    energy = sum(w * w - 1.0 for w in white.values())
    # the peak of the residual's excess, smoothed over ~0.2 s (a sample at 10 Hz)
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.1
    k = max(int(round(0.2 / dt)), 1)
    smooth = np.convolve(energy, np.ones(k) / k, mode="same")
    i_peak = int(np.argmax(smooth))
    t_peak = float(t[i_peak])
    per_phase = {}
    for p, m in phases.items():
        per_phase[p] = float(sum(float(w[m] @ w[m]) - int(m.sum()) for w in white.values()))
    pos = {p: max(v, 0.0) for p, v in per_phase.items()}
    total = sum(pos.values()) or 1.0
    phase = max(pos, key=pos.get) if pos else None
    near = {"front": abs(t_peak - 0.5 * (cross["front_on_s"] + cross["front_off_s"])),
            "rear": abs(t_peak - 0.5 * (cross["rear_on_s"] + cross["rear_off_s"]))}
    axle = min(near, key=near.get)
    out = {"phase": phase, "phase_share": pos.get(phase, 0.0) / total if phase else 0.0,
           "phase_excess_chi2": per_phase, "peak_time_s": t_peak, "nearest_axle": axle,
           "after_crossing_s": t_peak - cross[f"{axle}_on_s"], **cross}
    if susp is not None:
        d, v = susp
        j = 0 if axle == "front" else 1
        # where the excess is: the share of it while that axle's suspension compresses (the
        # stroke: a damper's side) and while it is compressed beyond ride height (a spring's)
        ex = np.clip(energy, 0.0, None)
        m = phases.get(phase, np.ones(t.size, bool)) if phase else np.ones(t.size, bool)
        tot = float(ex[m].sum()) or 1.0
        comp = float(ex[m & (v[:, j] > 0)].sum()) / tot
        out["compression_share"] = comp
        out["compressed_share"] = float(ex[m & (d[:, j] > 0)].sum()) / tot
        out["stroke"] = ("compression" if comp >= 0.6 else "rebound" if comp <= 0.4
                         else "both strokes")
        out["stroke_at_peak"] = "compression" if v[i_peak, j] > 0 else "rebound"
    return out


def _damped_cosine(t, p):
    a, sigma, wd, ph, c = p
    return a * np.exp(-sigma * t) * np.cos(wd * t + ph) + c


def fit_mode(t, y, f0: float | None = None, rate: float | None = None) -> dict | None:
    """A second-order mode fitted to ``y(t)``: ``A exp(-sigma t) cos(w_d t + phi) + c``.

    Started from the periodogram's peak (``scipy.signal.periodogram``, or ``f0`` Hz) and a
    few damping ratios, by bounded least squares. Returns ``{"freq_hz"`` (undamped natural
    frequency ``sqrt(w_d^2 + sigma^2) / 2 pi``), ``"damped_hz"``, ``"zeta"``, ``"share"`` (of
    ``y``'s variance about its mean explained), ``"peak_hz"}``, or None when ``y`` is too short.
    """
    import scipy.optimize
    import scipy.signal

    t = np.asarray(t, float)
    y = np.asarray(y, float)
    if t.size < 8:
        return None
    fs = rate or 1.0 / float(np.median(np.diff(t)))
    t = t - t[0]
    f, pxx = scipy.signal.periodogram(y, fs=fs, window="hann", detrend="constant")
    ok = (f > 0.3) & (f < 0.45 * fs)
    if not ok.any():
        return None
    peak = float(f[ok][np.argmax(pxx[ok])])
    ss = float(np.sum((y - y.mean()) ** 2))
    if ss <= 0:
        return None
    best = None
    for fz in {peak, f0 or peak}:
        for zeta in (0.05, 0.2, 0.5):
            wn = 2 * math.pi * fz
            sigma = zeta * wn
            wd = wn * math.sqrt(1 - zeta * zeta)
            a = float(np.max(np.abs(y - y.mean())))
            for ph in (0.0, math.pi / 2):  # the fit finds the rest of the phase
                p0 = [a, sigma, wd, ph, float(y.mean())]
                try:
                    r = scipy.optimize.least_squares(
                        lambda p: _damped_cosine(t, p) - y, p0,
                        bounds=([-np.inf, 0.0, 2 * math.pi * 0.2, -2 * math.pi, -np.inf],
                                [np.inf, 4 * math.pi * 0.45 * fs, 2 * math.pi * 0.48 * fs,
                                 2 * math.pi, np.inf]))
                except ValueError:
                    continue
                if best is None or r.cost < best.cost:
                    best = r
    if best is None:
        return None
    _, sigma, wd, _, _ = best.x
    wn = math.hypot(wd, sigma)
    return {"freq_hz": wn / (2 * math.pi), "damped_hz": wd / (2 * math.pi),
            "zeta": sigma / wn if wn > 0 else float("nan"),
            "share": max(0.0, 1.0 - 2.0 * float(best.cost) / ss), "peak_hz": peak}


def _band(drive, raw, channel, cross, vehicle) -> dict:
    from halfcar.analysis.compare import mode_table

    t = drive.t
    rate = 1.0 / float(np.median(np.diff(t)))
    y = raw[channel]
    out = {"channel": channel, "nyquist_hz": 0.5 * rate,
           "model_modes_hz": {m["name"]: m["damped_hz"] for m in mode_table(vehicle)}}
    import scipy.signal

    m = t >= cross["front_on_s"]
    if m.sum() >= 8:
        f, pxx = scipy.signal.periodogram(y[m], fs=rate, window="hann", detrend="constant")
        ok = f > 0.3
        if ok.any():
            out["peak_hz"] = float(f[ok][np.argmax(pxx[ok])])
    # the free ringing: after the rear axle has left the bump (what a mode leaves behind)
    w = (t >= cross["rear_off_s"]) & (t < cross["rear_off_s"] + MODE_WINDOW)
    mode = fit_mode(t[w], y[w], out.get("peak_hz"), rate) if w.sum() >= 8 else None
    out["mode"] = mode
    if mode is None or mode["share"] < MODE_MIN_SHARE or not mode["zeta"] < 0.7:
        out["suggests"] = "no single mode: the residual rings at no clear frequency"
        return out
    f = mode["freq_hz"]
    at = [(name, hz) for name, hz in out["model_modes_hz"].items()
          if hz > 0 and abs(f - hz) / hz <= MODE_MATCH]
    if at:
        name, hz = min(at, key=lambda x: abs(f - x[1]))
        out["model_mode"] = name
        out["suggests"] = (f"the model's own {name} mode ({hz:.2f} Hz) rings differently: its "
                           "damping or stiffness is off at this amplitude (a nonlinear damper "
                           "or spring)")
    else:
        out["model_mode"] = None
        out["suggests"] = (f"an extra resonance at {f:.2f} Hz (damping ratio "
                           f"{mode['zeta']:.2f}) that the model does not have: a mass on a "
                           "compliant mount (engine, battery) or a compliant phone holder")
    if f > 0.45 * rate:
        out["suggests"] += " (near the Nyquist rate: it may be an alias of a faster one)"
    return out


def _hinge(x, knee):
    return np.sign(x) * np.maximum(np.abs(x) - knee, 0.0)


def _amplitude(drive, raw, result, susp, mask) -> dict | None:
    """The axle residual forces regressed on the model's suspension rate and compression."""
    from halfcar.analysis.sparse_terms import axle_residual_forces

    if susp is None or not {"accel_z", "gyro_y"} <= set(raw) or mask.sum() < 12:
        return None
    v = result.vehicle
    d, rate = susp
    t = drive.t
    # body heave and pitch accelerations the model misses (gyro_y: + nose-down, REP-103)
    pitch_acc = np.gradient(-raw["gyro_y"], t)
    front, rear = axle_residual_forces(raw["accel_z"], pitch_acc, float(v.m3), float(v.I3),
                                       float(v.lf), float(v.lr))
    out = {}
    for j, (axle, force, b, k) in enumerate((("front", front, v.bf, v.kfs),
                                             ("rear", rear, v.br, v.krs))):
        b, k = float(np.asarray(b)), float(np.asarray(k))
        vv, dd, ff = rate[mask, j], d[mask, j], force[mask]
        v_knee = 0.5 * float(np.max(np.abs(vv)))
        d_knee = 0.5 * float(np.max(dd))  # compression side (a bump stop engages there)
        if not (v_knee > 0 and d_knee > 0):
            continue
        X = np.column_stack([vv, _hinge(vv, v_knee), dd, np.maximum(dd - d_knee, 0.0),
                             np.ones_like(vv)])
        coef, *_ = np.linalg.lstsq(X, ff, rcond=None)
        r2 = 1.0 - float(np.sum((ff - X @ coef) ** 2)) / (float(np.sum((ff - ff.mean()) ** 2))
                                                        or 1.0)
        # the missing force is + up on the body; the model's damper and spring push up by
        # b v and k d (v, d + compressing): the true slopes are b + c and k + c
        b_lo, b_hi = b + coef[0], b + coef[0] + coef[1]
        k_lo, k_hi = k + coef[2], k + coef[2] + coef[3]
        out[axle] = {"r2": r2, "rate_knee_m_s": v_knee, "damping_below_n_s_m": b_lo,
                     "damping_above_n_s_m": b_hi,
                     "damping_ratio_above": b_hi / b_lo if b_lo > 0 else float("nan"),
                     "compression_knee_m": d_knee, "stiffness_below_n_m": k_lo,
                     "stiffness_above_n_m": k_hi,
                     "stiffness_ratio_above": k_hi / k_lo if k_lo > 0 else float("nan")}
    if not out:
        return None
    says = []
    for axle, a in out.items():
        if a["r2"] < AMPLITUDE_MIN_R2:
            continue
        rd, rk = a["damping_ratio_above"], a["stiffness_ratio_above"]
        if rd < RATIO_LOW:
            says.append(f"{axle}: the damping above {a['rate_knee_m_s']:.2f} m/s is "
                        f"{100 * (1 - rd):.0f} % lower than below (digressive: a blow-off "
                        "valve)")
        elif rd > RATIO_HIGH:
            says.append(f"{axle}: the damping above {a['rate_knee_m_s']:.2f} m/s is "
                        f"{100 * (rd - 1):.0f} % higher than below (progressive damping)")
        if rk > RATIO_HIGH:
            says.append(f"{axle}: the stiffness beyond {1000 * a['compression_knee_m']:.0f} mm "
                        f"of compression is {rk:.1f}x that below (a bump stop or a "
                        "progressive spring)")
        elif 0 < rk < RATIO_LOW:
            says.append(f"{axle}: the stiffness beyond {1000 * a['compression_knee_m']:.0f} mm "
                        f"of compression is {100 * (1 - rk):.0f} % lower (a softening spring)")
    return {"axles": out, "suggests": says}


def describe_residual(drive, result, road, phases: dict | None = None) -> dict:
    """The residual of ``result`` (a fitted model) on ``drive``, in physical terms.

    Parameters
    ----------
    drive : :class:`halfcar.calibration.measured_drive.Drive` (whitened by the quiet noise).
    result : :class:`halfcar.calibration.fit.FitResult` of the model whose residual is said.
    road : the road the model was fitted on.
    phases : phase name -> sample mask (the diagnosis' windows); default from the crossings.

    Returns
    -------
    dict
        ``channel``, ``location``, ``band``, ``amplitude`` (or None) with numbers and units in
        their keys' names, and ``text``: the plain-language lines.
    """
    raw, white = _residuals(drive, result)
    cross = _crossings(drive, result, road)
    t = drive.t
    if phases is None:
        phases = {"approach": t < cross["front_on_s"],
                  "front-axle event": (t >= cross["front_on_s"]) & (t < cross["rear_on_s"]),
                  "rear-axle event": (t >= cross["rear_on_s"]) & (t < cross["rear_off_s"] + 1),
                  "free decay": t >= cross["rear_off_s"] + 1}
    channel = _channel(white)
    susp = _suspension(drive, result, road)
    location = _location(drive, white, cross, phases, susp)
    band = _band(drive, raw, channel["channel"], cross, result.vehicle)
    event = t >= cross["front_on_s"] - 0.1
    amplitude = _amplitude(drive, raw, result, susp, event)
    text = [f"channel: {100 * channel['share']:.0f} % of the excess is in the "
            f"{channel['name']} ({channel['channel']})"]
    loc = (f"location: mostly in the {location['phase']} ({100 * location['phase_share']:.0f} "
           f"% of the excess); its peak at {location['peak_time_s']:.2f} s is "
           f"{location['after_crossing_s']:+.2f} s from the {location['nearest_axle']} axle "
           f"meeting the bump (front {cross['front_on_s']:.2f} s, rear "
           f"{cross['rear_on_s']:.2f} s at {cross['speed_m_s']:.2f} m/s, wheelbase "
           f"{cross['wheelbase_m']:.2f} m)")
    if "stroke" in location:
        loc += (f"; {100 * location['compression_share']:.0f} % of it while that suspension "
                f"compresses ({location['stroke']}), "
                f"{100 * location['compressed_share']:.0f} % while it is compressed beyond "
                "ride height")
    text.append(loc)
    mode = band.get("mode")
    btxt = "band: "
    if "peak_hz" in band:
        btxt += f"spectral peak {band['peak_hz']:.2f} Hz; "
    if mode is not None:
        btxt += (f"a second-order mode fitted to the ringing after the rear axle: "
                 f"{mode['freq_hz']:.2f} Hz, damping ratio {mode['zeta']:.2f}, explaining "
                 f"{100 * mode['share']:.0f} % of it; ")
    text.append(btxt + band["suggests"])
    if amplitude is not None:
        if amplitude["suggests"]:
            text += [f"amplitude: {s}" for s in amplitude["suggests"]]
        else:
            text.append("amplitude: no clear dependence on the suspension's rate or travel")
    return {"channel": channel, "location": location, "band": band, "amplitude": amplitude,
            "text": text}


__all__ = ["CHANNEL_NAMES", "describe_residual", "fit_mode"]
