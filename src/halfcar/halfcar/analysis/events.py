"""Road events (bumps, humps, potholes, kerbs) in a long recording, in time linear in the samples.

:func:`find_events` takes a raw :class:`~halfcar.sim.imu.ImuSeries` of any rate and
length (accelerometer only or with a gyro) and returns :class:`Event` records:
the time the front tyre meets the event, a confidence, the kind and sign when it
can tell, the speed there (and where that speed came from) and a
:meth:`Event.window` to analyse. :func:`event_drive` cuts an event's sub-drive
as a :class:`halfcar.calibration.measured_drive.Drive` for ``compare``/``fit``/``diagnose``.

Method (every step a filter, a running statistic or a per-candidate search of
bounded size; nothing N x N):

1. **Rate.** :func:`halfcar.io.resample.decimate_imu` brings the series to the model's
   analysis rate (about 5x the wheel-hop mode, ~100 Hz), splitting it at gaps; each
   segment is searched on its own.
2. **Vertical and pitch axes of the phone.** Gravity's direction in the phone frame
   is the accelerometer low-passed at 0.2 Hz (the mount may be tilted any way and
   moves with braking); the vertical signal is the specific force along it. With a
   gyro, the pitch axis is the horizontal direction of the band-passed angular
   velocity's largest variance (road events pitch a car far more than they roll it).
3. **Transients.** Both are band-passed (2-30 Hz: wheel hop and the impulse of a
   short event; slow body motion, braking and gravity out), squared, divided by a
   robust noise level and summed; a 0.2 s moving mean of that is the envelope, and a
   60 s running median of it the background (rough road, engine). Peaks of
   envelope / background above ``threshold`` are candidate axle crossings.
4. **Front and rear axle.** A road event shows twice: the rear tyre meets it
   ``wheelbase / v`` after the front. For each candidate (earliest first) the rear
   crossing is the lag in ``[wheelbase / v_max, wheelbase / v_min]`` whose
   transient best matches the front's -- same sign on the vertical signal, opposite
   sign on the pitch rate -- restricted to lags near ``wheelbase / v`` when the
   speed is known. Candidates inside the pair are part of the same event.
5. **Speed.** From the speed profile (bag topic) when there is one; else from the
   axle delay ``wheelbase / (t_rear - t_front)``; else the scenario's speed.
6. **Kind.** A symmetric bump pushes the body up as the tyre climbs and down as it
   drops off, so the sign is the order: the first strong lobe of the impulsive band
   at the front (and rear) crossing, up for a bump/hump/kerb, down for a pothole. A
   rising event whose energy is mostly in the body band (0.5-3 Hz, scaled by speed)
   is a long hump.

The confidence is ``(1 - 2^(-r / threshold)) (2 + m) / 3`` with ``r`` the event's
peak ratio and ``m`` in [0, 1] the front/rear match: 1/3 at the threshold without a
rear match, 1/2 with a perfect one, towards 1 for strong events. It ranks events; it
is not a calibrated probability.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.ndimage
import scipy.signal

from halfcar.calibration.speed_profile import SpeedProfile
from halfcar.io.resample import decimate_imu
from halfcar.sim.imu import ImuSeries

#: Envelope / background ratio of a candidate axle crossing.
THRESHOLD = 11.0
#: Working memory of the search per input sample (bytes), for the budget check.
BYTES_PER_SAMPLE = 400
#: Events reported at or above this confidence.
MIN_CONFIDENCE = 0.35
#: Speeds (m/s) the axle-delay search covers.
V_MIN, V_MAX = 1.0, 40.0
BAND_HZ = (2.0, 30.0)
BODY_BAND_HZ = (0.5, 3.0)
#: Crossings closer than wheelbase / this speed (+0.3 s) belong to one event when the speed is
#: unknown (m/s).
CLUSTER_SPEED = 2.5
SIGN_WINDOW_S = 0.25
ENVELOPE_S = 0.2
BACKGROUND_S = 60.0
GRAVITY_LOWPASS_HZ = 0.2
#: Default span of an event's window before the front crossing and after the rear one (s).
PRE_S, POST_S = 1.0, 2.5
#: A rising event is a hump when its low-frequency share exceeds LONG_SHARE at
#: LONG_SHARE_SPEED m/s (the limit scales as 1 / speed: slow driving lowers every
#: event's frequencies). Tuned on the bundled long drive; a heuristic.
LONG_SHARE, LONG_SHARE_SPEED = 0.15, 5.0
#: Above this multiple of that limit an event has no sharp edge: its sign from the body band.
SMOOTH_SHARE_FACTOR = 2.5


@dataclass(frozen=True)
class Event:
    """One road event found in a recording.

    Attributes
    ----------
    index : 0-based, in time order.
    time : when the front tyre meets the event (s, the recording's clock).
    rear_time : when the rear tyre meets it (s), if its transient was matched.
    confidence : ranking score in [0, 1] (see the module docstring).
    kind : "bump", "hump", "pothole" or None when it cannot tell.
    sign : +1 the road rises (bump, hump, kerb up), -1 it dips (pothole), 0 unknown.
    speed : m/s at the event (None if no source gave one).
    speed_source : "speed topic", "axle delay", "scenario" or "given" (a constant passed in).
    speed_axle_delay : m/s from ``wheelbase / (rear_time - time)`` (a check on the topic).
    peak_ratio : envelope / background at the front crossing.
    wheelbase : m, of the vehicle used.
    segment : index of the gap-free segment the event lies in.
    low_frequency_share : peak body-band (0.5-3 Hz) over impulsive-band (2-30 Hz) energy of
        the front crossing; large for a long hump (what tells it from a short bump).
    """

    index: int
    time: float
    rear_time: float | None
    confidence: float
    kind: str | None
    sign: int
    speed: float | None
    speed_source: str | None
    speed_axle_delay: float | None
    peak_ratio: float
    wheelbase: float
    segment: int = 0
    low_frequency_share: float | None = None
    extra: dict = field(default_factory=dict, compare=False)

    def window(self, pre: float = PRE_S, post: float = POST_S) -> tuple[float, float]:
        """``(start, end)`` (s) to analyse: ``pre`` before the front crossing to ``post``
        after the rear one (the rear crossing estimated from the speed if unmatched)."""
        rear = self.rear_time
        if rear is None:
            rear = self.time + (self.wheelbase / self.speed if self.speed else 1.0)
        return (self.time - pre, rear + post)

    def to_dict(self) -> dict:
        d = {k: v for k, v in vars(self).items() if k != "extra"}
        d["window_s"] = list(self.window())
        d.update(self.extra)
        return d


@dataclass
class EventScan:
    """What :func:`scan_events` found and how: events, the resampling record, notes."""

    events: list
    resample: dict
    speed_source: str | None
    rate: float
    duration: float
    n_candidates: int
    has_gyro: bool
    notes: list = field(default_factory=list)

    def to_dict(self) -> dict:
        return {"events": [e.to_dict() for e in self.events], "resample": self.resample,
                "speed_source": self.speed_source, "rate_hz": self.rate,
                "duration_s": self.duration, "n_candidates": self.n_candidates,
                "has_gyro": self.has_gyro, "notes": list(self.notes)}


def has_gyro(imu: ImuSeries) -> bool:
    """False when the series carries no angular velocity (None, all NaN, REP-145 -1 or
    all exactly zero)."""
    g = imu.gyro
    if g is None or g.size == 0 or not np.any(np.isfinite(g)):
        return False
    cov = imu.meta.get("covariance", {}).get("angular_velocity") if isinstance(
        imu.meta.get("covariance"), dict) else None
    if cov is not None and np.all(np.asarray(cov)[..., 0] == -1.0):
        return False
    return bool(np.any(g[np.isfinite(g)] != 0.0))


def _robust_std(x) -> float:
    x = x[np.isfinite(x)]
    if x.size == 0:
        return 1.0
    s = 1.4826 * float(np.median(np.abs(x - np.median(x))))
    return s if s > 0 else float(np.std(x)) or 1.0


def _moving_mean(x, n):
    n = max(1, int(n))
    c = np.concatenate([[0.0], np.cumsum(x)])
    half = n // 2
    i = np.arange(x.size)
    lo = np.clip(i - half, 0, x.size)
    hi = np.clip(i - half + n, 0, x.size)
    return (c[hi] - c[lo]) / np.maximum(hi - lo, 1)


def _running_median(x, n_window, stride):
    """Running median over ``n_window`` samples, evaluated every ``stride`` samples and
    interpolated back (cost O(N / stride * n_window / stride))."""
    xs = x[::stride]
    w = max(3, int(n_window // stride) | 1)
    if w >= xs.size:
        return np.full(x.shape, float(np.median(xs)))
    m = scipy.ndimage.median_filter(xs, size=w, mode="nearest")
    return np.interp(np.arange(x.size), np.arange(xs.size) * stride, m)


def _bandpass(order, band, rate):
    """Butterworth band-pass (SOS), its upper edge kept below 0.45 x the rate (a 10 Hz phone
    keeps 2-4.5 Hz of the 2-30 Hz band)."""
    hi = min(band[1], 0.45 * rate)
    lo = min(band[0], 0.5 * hi)
    return scipy.signal.butter(order, (lo, hi), btype="bandpass", fs=rate, output="sos")


def _axes(acc, gyr, rate):
    """Unit gravity direction (N, 3) and the pitch axis (3,) of the phone, or None."""
    sos = scipy.signal.butter(2, GRAVITY_LOWPASS_HZ, fs=rate, output="sos")
    padlen = min(acc.shape[0] - 1, int(3 * rate / GRAVITY_LOWPASS_HZ))
    g = scipy.signal.sosfiltfilt(sos, acc, axis=0, padlen=padlen)
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    if gyr is None:
        return g, None
    sos_b = _bandpass(2, BAND_HZ, rate)
    w = scipy.signal.sosfiltfilt(sos_b, gyr, axis=0, padlen=min(gyr.shape[0] - 1, 3 * int(rate)))
    g_mean = np.mean(g, axis=0)
    g_mean /= np.linalg.norm(g_mean)
    P = np.eye(3) - np.outer(g_mean, g_mean)  # horizontal plane
    wh = w @ P
    cov = wh.T @ wh
    axis = np.linalg.eigh(cov)[1][:, -1]
    return g, axis / np.linalg.norm(axis)


def _norm_xcorr(seg, template):
    """Normalised correlation of ``template`` (m) against every offset of ``seg``."""
    m = template.size
    if seg.size < m or m < 2:
        return np.zeros(0)
    tc = template - template.mean()
    tn = np.sqrt(tc @ tc) or 1.0
    num = np.correlate(seg, tc, mode="valid")
    c1 = np.concatenate([[0.0], np.cumsum(seg)])
    c2 = np.concatenate([[0.0], np.cumsum(seg * seg)])
    s1 = c1[m:] - c1[:-m]
    s2 = c2[m:] - c2[:-m]
    var = np.maximum(s2 - s1 * s1 / m, 1e-300)
    return num / (tn * np.sqrt(var))


def _scan_segment(seg: ImuSeries, *, use_gyro, wheelbase, profile, threshold, v_prior=None):
    rate = 1.0 / float(np.median(np.diff(seg.t)))
    n = len(seg)
    if n < int(4 * rate):
        return [], 0
    acc = seg.accel
    gyr = seg.gyro if use_gyro else None
    g_dir, pitch_axis = _axes(acc, gyr, rate)
    a_v = np.einsum("ij,ij->i", acc, g_dir)
    a_v = a_v - _moving_mean(a_v, int(5 * rate))
    pad = min(n - 1, 3 * int(rate))
    sos = _bandpass(4, BAND_HZ, rate)
    sa = scipy.signal.sosfiltfilt(sos, a_v, padlen=pad)
    sos_body = _bandpass(4, BODY_BAND_HZ, rate)
    sb = scipy.signal.sosfiltfilt(sos_body, a_v, padlen=pad)
    sg = None
    if pitch_axis is not None:
        sg = scipy.signal.sosfiltfilt(sos, gyr @ pitch_axis, padlen=pad)
    # detection energy: the accelerometer's impulsive band and its body band (the gyro's
    # sensor noise only thickens the tail of the background; it serves the rear match)
    sd_a, sd_b = _robust_std(sa), _robust_std(sb)
    energy = (sa / sd_a) ** 2 + (sb / sd_b) ** 2
    env = _moving_mean(energy, int(ENVELOPE_S * rate))
    stride = max(1, int(rate // 10))
    bg = np.maximum(_running_median(env, int(BACKGROUND_S * rate), stride), 1e-12)
    ratio = env / bg
    fast = _moving_mean((sa / sd_a) ** 2, max(1, int(0.04 * rate))) / bg
    peaks, _ = scipy.signal.find_peaks(ratio, height=0.5 * threshold,
                                       distance=max(1, int(0.1 * rate)))
    n_cand = int(peaks.size)
    # clusters: an event's crossings (front and rear axle, entry and exit of a long hump)
    clusters = []
    for p in peaks:
        v = float(profile.speed_at(seg.t[p])) if profile is not None else v_prior
        gap = (min(1.5 * wheelbase / v + 0.3, 2.5) if v and v > 0.5
               else wheelbase / CLUSTER_SPEED + 0.3)
        if clusters and (seg.t[p] - seg.t[clusters[-1][-1]]) <= gap:
            clusters[-1].append(p)
        else:
            clusters.append([p])
    out = []
    lag_lo = max(1, int(math.floor(wheelbase / V_MAX * rate)))
    lag_hi = int(math.ceil(wheelbase / V_MIN * rate))
    half = int(0.15 * rate)
    for cl in clusters:
        cl = np.asarray(cl)
        top = float(ratio[cl].max())
        if top < threshold:
            continue
        # the front crossing: the first member that is a real part of this event (a rough-road
        # blip just before a big event must not pull its time earlier)
        p = int(cl[np.argmax(ratio[cl] >= max(0.5 * threshold, min(threshold, 0.2 * top)))])
        # onset: back from the first crossing's peak to where the short envelope is quiet
        # (the impulsive peak lies within the 0.2 s mean's span around p; the rise before it
        # is at most 0.15 s, so a rough-road blip further back cannot move the onset)
        half_env = int(0.5 * ENVELOPE_S * rate)
        lo = max(0, p - half_env)
        pk = lo + int(np.argmax(fast[lo:min(n, p + half_env + 1)]))
        lo = max(0, pk - int(0.15 * rate))
        quiet = np.flatnonzero(fast[lo:pk] < max(0.1 * fast[pk], 2.0))
        onset = lo + quiet[-1] + 1 if quiet.size else max(0, pk - int(0.05 * rate))
        wb = slice(onset, min(n, onset + int(0.6 * rate)))
        lf_share = float(np.max((sb[wb] / sd_b) ** 2) / max(np.max((sa[wb] / sd_a) ** 2), 1e-12))
        v_here = float(profile.speed_at(seg.t[onset])) if profile is not None else v_prior
        share_limit = LONG_SHARE * (LONG_SHARE_SPEED / v_here if v_here else 1.0)
        long_event = lf_share > share_limit
        if long_event:
            # a smooth, long event: its body-band response starts before the impulsive one;
            # back along the (0.2 s mean) envelope to where it rises, plus half that mean
            # (down the slope only, at most 0.6 s: never into an earlier transient)
            floor = max(0.1 * ratio[p], 2.0)
            i = onset
            stop = max(0, onset - int(0.6 * rate))
            while i > stop and ratio[i - 1] < ratio[i] and ratio[i - 1] > floor:
                i -= 1
            onset = min(onset, i + int(0.5 * ENVELOPE_S * rate))
        t_front = float(seg.t[onset])
        v_topic = float(profile.speed_at(t_front)) if profile is not None else None
        extent = float(seg.t[cl[-1]] - seg.t[p])
        # rear-axle search on the impulsive band
        a0, a1 = max(0, onset - half // 2), min(n, onset + 2 * half)
        # the rear crossing lies within the cluster (or where the known speed puts it)
        reach = extent + 0.3
        if v_topic is not None and v_topic > 0.5:
            reach = max(reach, 1.25 * wheelbase / v_topic)
        hi_lag = min(lag_hi, int(reach * rate))
        s0, s1 = a0 + lag_lo, min(n, a1 + hi_lag)
        rear_idx, match = None, 0.0
        if s1 - s0 > a1 - a0:
            score = _norm_xcorr(sa[s0:s1], sa[a0:a1])
            if sg is not None:
                score = 0.5 * (score - _norm_xcorr(sg[s0:s1], sg[a0:a1]))
            lags = lag_lo + np.arange(score.size)
            allowed = np.ones(score.size, bool)
            if v_topic is not None and v_topic > 0.5:
                expect = wheelbase / v_topic * rate
                allowed = np.abs(lags - expect) <= max(0.2 * expect, 0.06 * rate)
            elif v_prior is not None:  # a scenario's speed: only a loose prior
                expect = wheelbase / v_prior * rate
                allowed = np.abs(lags - expect) <= 0.4 * expect
            idx = np.clip(pk + lags, 0, n - 1)
            ok = allowed & (ratio[idx] >= 0.2 * threshold)
            if np.any(ok):
                j = int(np.argmax(np.where(ok, score, -np.inf)))
                rear_idx, match = int(onset + lags[j]), float(score[j])
        t_rear = float(seg.t[rear_idx]) if rear_idx is not None and match > 0.2 else None
        v_delay = wheelbase / (t_rear - t_front) if t_rear is not None else None
        # sign: a symmetric bump pushes the body up as the tyre climbs and down as it
        # drops off, so only the order tells: the first strong lobe of the impulsive band
        # (a clearly long smooth hump has no sharp edge: there the body band's first lobe)
        if lf_share > SMOOTH_SHARE_FACTOR * share_limit:
            sign = _first_lobe(sb, onset, rate, span=0.6)
        else:
            sign = _first_lobe(sa, onset, rate)
            if t_rear is not None:
                sign_r = _first_lobe(sa, rear_idx, rate)
                sign = sign if sign == sign_r or sign_r == 0 else (sign if match < 0.5 else 0)
        conf_peak = 1.0 - math.exp(-math.log(2) * top / threshold)
        conf = float(conf_peak * (2.0 + max(0.0, min(1.0, match))) / 3.0)
        out.append({"onset": onset, "peak": p, "t_front": t_front, "t_rear": t_rear,
                    "match": match, "ratio": top, "sign": sign, "lf_share": lf_share,
                    "v_topic": v_topic, "v_delay": v_delay, "confidence": conf,
                    "extent": extent, "n_crossings": int(cl.size)})
    return out, n_cand


def _first_lobe(x, i0, rate, span: float = 0.3) -> int:
    """Sign of the first sample from 0.05 s before ``i0`` above half the transient's peak
    (the peak over ``span`` s)."""
    a = max(0, i0 - int(0.05 * rate))
    b = min(x.size, i0 + int(span * rate))
    if b - a < 2:
        return 0
    w = x[a:b]
    k = np.flatnonzero(np.abs(w) >= 0.5 * np.max(np.abs(w)))
    return int(np.sign(w[k[0]])) if k.size else 0


def _profile_source(profile) -> str:
    """"speed topic" for a measured profile, "given" for a constant the caller stated."""
    return "given" if profile.source in ("given", "constant") else "speed topic"


def scan_events(imu: ImuSeries, *, speed=None, vehicle=None, scenario_speed: float | None = None,
                threshold: float = THRESHOLD, min_confidence: float = MIN_CONFIDENCE,
                rate: float | None = None, use_gyro: bool | None = None) -> EventScan:
    """Find the road events in ``imu`` and say how (see :func:`find_events`)."""
    from halfcar.vehicle.params import VehicleParams

    vehicle = VehicleParams() if vehicle is None else vehicle
    wheelbase = float(np.max(vehicle.wheelbase))
    profile = speed
    if speed is not None and not isinstance(speed, SpeedProfile):
        v = float(speed)
        profile = SpeedProfile.constant(v, -1e12, 1e12)
        profile = replace(profile, source="given")
    if scenario_speed is not None and not (np.isfinite(scenario_speed) and scenario_speed > 0):
        raise ValueError(f"scenario_speed must be finite and > 0 m/s; got {scenario_speed!r}")
    if not (np.isfinite(threshold) and threshold > 1):
        raise ValueError(f"threshold must be finite and > 1; got {threshold!r}")
    gyro_ok = has_gyro(imu) if use_gyro is None else bool(use_gyro)
    if len(imu) < 2:
        raise ValueError(f"find_events: the IMU series has {len(imu)} sample(s)")
    from halfcar.common.budget import require

    # measured peak: 120-210 B per sample (tracemalloc) on top of the input; 400 is the bound
    require(BYTES_PER_SAMPLE * len(imu), f"find_events: {len(imu)} IMU samples")
    res = decimate_imu(imu, rate, vehicle=vehicle)
    notes = [res.record.describe()]
    if not gyro_ok:
        notes.append("no gyro: events from the accelerometer alone (no pitch-sign check of "
                     "the rear axle)")
    events, n_cand = [], 0
    for si, seg in enumerate(res.segments):
        found, nc = _scan_segment(seg, use_gyro=gyro_ok, wheelbase=wheelbase, profile=profile,
                                  threshold=threshold, v_prior=scenario_speed)
        n_cand += nc
        for f in found:
            if f["confidence"] < min_confidence:
                continue
            if f["v_topic"] is not None:
                v, src = f["v_topic"], _profile_source(profile)
            elif f["v_delay"] is not None:
                v, src = f["v_delay"], "axle delay"
            elif scenario_speed is not None:
                v, src = float(scenario_speed), "scenario"
            else:
                v, src = None, None
            kind = None
            if f["sign"] > 0:
                # a long hump is mostly body-band energy; any event is, the slower it is driven
                limit = LONG_SHARE * (LONG_SHARE_SPEED / v if v else 1.0)
                kind = "hump" if f["lf_share"] > limit else "bump"
            elif f["sign"] < 0:
                kind = "pothole"
            events.append(Event(0, f["t_front"], f["t_rear"], f["confidence"], kind, f["sign"],
                                v, src, f["v_delay"], f["ratio"], wheelbase, si,
                                f["lf_share"],
                                {"rear_match": f["match"], "n_crossings": f["n_crossings"]}))
    events.sort(key=lambda e: e.time)
    events = [replace(e, index=i) for i, e in enumerate(events)]
    src = None
    if profile is not None:
        src = _profile_source(profile)
    elif events:
        src = "axle delay"
    duration = float(np.ptp(imu.t[np.isfinite(imu.t)])) if len(imu) else 0.0
    return EventScan(events, res.record.to_dict(), src, res.record.output_rate, duration, n_cand,
                     gyro_ok, notes)


def find_events(imu: ImuSeries, *, speed=None, vehicle=None, scenario_speed: float | None = None,
                threshold: float = THRESHOLD, min_confidence: float = MIN_CONFIDENCE,
                rate: float | None = None, use_gyro: bool | None = None) -> list[Event]:
    """The road events in a recording, in time order.

    Parameters
    ----------
    imu : raw samples, any rate and length; gyro optional.
    speed : a :class:`~halfcar.calibration.speed_profile.SpeedProfile` (e.g. from
        :func:`halfcar.calibration.speed_profile.read_speed_profile`) or a constant speed (m/s).
        When None, the speed of each event comes from its axle delay, else from
        ``scenario_speed``.
    vehicle : :class:`~halfcar.vehicle.params.VehicleParams` (wheelbase, modes); Table 3 SUV
        by default.
    threshold : envelope / background ratio of an axle crossing.
    min_confidence : events below it are dropped.
    rate : analysis rate (Hz); default from the vehicle's modes.
    use_gyro : force the gyro on/off; default: used when present.
    """
    return scan_events(imu, speed=speed, vehicle=vehicle, scenario_speed=scenario_speed,
                       threshold=threshold, min_confidence=min_confidence, rate=rate,
                       use_gyro=use_gyro).events


def event_imu(imu: ImuSeries, event: Event, *, pre: float = PRE_S,
              post: float = POST_S) -> ImuSeries:
    """The raw samples of ``event``'s window (a new series; ``imu`` is not changed)."""
    a, b = event.window(pre, post)
    m = (imu.t >= a) & (imu.t <= b)
    return imu.slice(m)


def event_drive(imu: ImuSeries, event: Event, *, pre: float = PRE_S, post: float = POST_S,
                channels=None, speed: float | None = None, rate: float | None = None,
                vehicle=None, name: str | None = None, speed_profile=None):
    """An event's sub-drive as a :class:`halfcar.calibration.measured_drive.Drive` (for compare /
    fit / diagnose).

    The window's raw samples are decimated to the analysis rate (the longest gap-free
    piece is kept); the channels are ``accel_x``, ``accel_z`` and, when the series has
    a gyro, ``gyro_y``; the speed is the event's (or ``speed``). The road to give
    ``compare`` is the event's shape placed anywhere: its arrival time is fitted.
    ``speed_profile`` (the bag's measured speed,
    :class:`~halfcar.calibration.speed_profile.SpeedProfile`)
    rides on the drive when it covers the window: the model then follows it.
    """
    from halfcar.calibration.measured_drive import drive_from_imu

    sub = event_imu(imu, event, pre=pre, post=post)
    if len(sub) < 10:
        raise ValueError(f"event {event.index}: its window {event.window(pre, post)} holds "
                         f"{len(sub)} samples")
    seg = decimate_imu(sub, rate, vehicle=vehicle).longest
    if channels is None:
        channels = ("accel_x", "accel_z", "gyro_y") if has_gyro(imu) else ("accel_x", "accel_z")
    v = speed if speed is not None else event.speed
    if v is None:
        raise ValueError(f"event {event.index}: no speed (no speed topic, no axle delay, no "
                         "scenario speed); give speed=")
    d = drive_from_imu(seg, float(v), name=name or f"event {event.index}",
                       channels=tuple(channels))
    if speed_profile is not None and len(speed_profile) >= 2 and \
            speed_profile.t[0] <= d.t[0] + 1.0 and speed_profile.t[-1] >= d.t[-1] - 1.0:
        d = d.with_speed_profile(speed_profile)
    return d


def select_events(events, which) -> list[Event]:
    """Events chosen by a CLI-style selector: ``"all"``, an index, or ``"0,2,5"``."""
    if which is None or (isinstance(which, str) and which.strip().lower() == "all"):
        return list(events)
    if isinstance(which, (int, np.integer)):
        which = [int(which)]
    elif isinstance(which, str):
        try:
            which = [int(x) for x in which.split(",") if x.strip()]
        except ValueError:
            raise ValueError(f"event selector must be 'all' or indices like '0,2'; got "
                             f"{which!r}") from None
    n = len(events)
    bad = [i for i in which if not 0 <= i < n]
    if bad:
        raise ValueError(f"event index {bad[0]} out of range: {n} event(s) found "
                         f"(0..{n - 1})")
    return [events[i] for i in which]


def match_truth(events, truth_times, tolerance: float = 0.3, truth_ends=None) -> dict:
    """Score found events against known front-crossing times (for tests and benchmarks).

    A true event spans ``[start, end]`` (the front tyre entering and leaving it;
    ``truth_ends`` default: the starts); a found event within ``tolerance`` s of that span
    matches it. Each true event takes at most one found event (nearest first). Returns
    counts, the recall, the false events and the time errors against the starts.
    """
    starts = np.asarray(truth_times, dtype=float)
    ends = starts if truth_ends is None else np.asarray(truth_ends, dtype=float)
    order = np.argsort(starts)
    starts, ends = starts[order], ends[order]
    times = np.array([e.time for e in events], dtype=float)
    used = np.zeros(times.size, bool)
    errors, missed = [], []
    for a, b in zip(starts, ends, strict=True):
        if times.size == 0:
            missed.append(float(a))
            continue
        d = np.maximum(a - times, 0.0) + np.maximum(times - b, 0.0)
        d = np.where(used, np.inf, d)
        j = int(np.argmin(d))
        if d[j] <= tolerance:
            used[j] = True
            errors.append(float(times[j] - a))
        else:
            missed.append(float(a))
    return {"n_true": int(starts.size), "n_found": int(len(errors)),
            "recall": len(errors) / starts.size if starts.size else 1.0,
            "n_false": int((~used).sum()), "false_times": times[~used].tolist(),
            "missed_times": missed, "time_errors": errors,
            "max_abs_time_error": float(np.max(np.abs(errors))) if errors else None}
