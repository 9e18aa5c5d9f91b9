"""Anti-aliased decimation of an IMU series to the rate the half-car model needs.

A phone logs at 50-400 Hz; the model's content ends a little above the highest
wheel-hop mode (about 17.5 Hz for the Table 3 SUV). :func:`decimate_imu` brings a
raw :class:`~halfcar.sim.imu.ImuSeries` down to an analysis rate of at least
``ANALYSIS_FACTOR`` times that mode, and returns a :class:`ResampleRecord` that says
what it chose and why, and what it found wrong with the time stamps.

Steps, all linear in the number of samples:

1. **Stamps.** Samples are put in time order (stable); the number of backward
   steps in the recorded order and of duplicate stamps (same time, the first is
   kept) are reported.
2. **Gaps.** A step longer than ``gap_factor`` median sample periods (and than the median
   plus 8 robust standard deviations of the steps, so heavy stamp jitter is not a gap), or
   than ``max_gap`` s when given, is a gap: the series is split there into segments and nothing is
   ever interpolated across it. Each gap is reported (start, end, length).
3. **Jitter.** When a segment's steps scatter by more than ``jitter_tol`` of the
   period (or a few samples are missing), the segment is put on a uniform grid at
   its own median rate by linear interpolation between neighbouring samples (at
   most ``gap_factor`` periods apart). Otherwise the samples are used as they are.
4. **Decimation.** By the largest *integer* factor ``q`` that keeps the output at or
   above the target rate (so the output instants are input instants and the rate is
   never raised). The anti-alias filter is a linear-phase Kaiser-window FIR
   (:func:`scipy.signal.firwin`, 60 dB stop band from the new Nyquist frequency, pass
   band up to ``PASS_FRACTION`` of it with < 0.02 dB ripple), applied with its delay
   removed (zero phase) by :func:`scipy.signal.upfirdn`, which computes only the kept
   outputs. The ends are padded by odd reflection (as :func:`scipy.signal.filtfilt`
   does) so gravity on accel z does not ring at the edges.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.signal

from halfcar.sim.imu import ImuSeries

#: Analysis rate = this many times the highest natural frequency of the model.
ANALYSIS_FACTOR = 5.0
#: The anti-alias filter keeps (within 0.02 dB) frequencies up to this fraction of the new
#: Nyquist frequency and removes (>= 60 dB) everything above it.
PASS_FRACTION = 0.8
STOP_DB = 60.0
#: A step longer than this many median periods is a gap (the series is split there).
GAP_FACTOR = 3.0
#: Relative scatter of the sample steps above which a segment is put on a uniform grid.
JITTER_TOL = 0.02


@dataclass
class Gap:
    """A hole in the stamps: no sample between ``start`` and ``end`` (s)."""

    start: float
    end: float

    @property
    def length(self) -> float:
        return self.end - self.start

    def to_dict(self) -> dict:
        return {"start_s": self.start, "end_s": self.end, "length_s": self.length}


@dataclass
class ResampleRecord:
    """What :func:`decimate_imu` did, in words and numbers (``to_dict`` is JSON-able)."""

    input_rate: float
    target_rate: float
    output_rate: float
    factor: int
    reason: str
    n_input: int
    n_output: int
    n_backward: int = 0
    n_duplicate: int = 0
    n_nonfinite: int = 0
    gaps: list = field(default_factory=list)
    regridded: list = field(default_factory=list)  # per segment: True if put on a uniform grid
    jitter: list = field(default_factory=list)  # per segment: relative std of the steps
    filter_taps: int = 0
    warnings: list = field(default_factory=list)

    def to_dict(self) -> dict:
        d = {k: v for k, v in vars(self).items() if k != "gaps"}
        d["gaps"] = [g.to_dict() for g in self.gaps]
        return d

    def describe(self) -> str:
        parts = [self.reason]
        if self.n_backward or self.n_duplicate:
            parts.append(f"{self.n_backward} backward stamp(s), {self.n_duplicate} duplicate "
                         "stamp(s) (sorted; first of each duplicate kept)")
        if self.n_nonfinite:
            parts.append(f"{self.n_nonfinite} sample(s) with non-finite stamp or accel dropped")
        if self.gaps:
            longest = max(g.length for g in self.gaps)
            parts.append(f"{len(self.gaps)} gap(s) (longest {longest:.3g} s): split into "
                         f"{len(self.gaps) + 1} segments, nothing interpolated across them")
        if any(self.regridded):
            parts.append("jittered stamps put on a uniform grid (linear interpolation between "
                         "neighbours)")
        return "; ".join(parts + self.warnings)


@dataclass
class Resampled:
    """Segments of uniformly sampled IMU data (split at the gaps) and the record."""

    segments: list
    record: ResampleRecord

    @property
    def longest(self) -> ImuSeries:
        return max(self.segments, key=len)


def analysis_rate(vehicle=None, factor: float = ANALYSIS_FACTOR) -> tuple[float, str]:
    """The rate the model needs: ``factor`` x its highest natural frequency, and why.

    ``vehicle`` is a :class:`~halfcar.vehicle.params.VehicleParams` (default: Table 3 SUV).
    """
    from halfcar.vehicle.model import modes
    from halfcar.vehicle.params import VehicleParams

    vehicle = VehicleParams() if vehicle is None else vehicle
    f_max = float(np.max(modes(vehicle).natural_hz))
    rate = factor * f_max
    return rate, (f"{factor:g} x the highest natural frequency of the model "
                  f"({f_max:.1f} Hz, wheel hop) = {rate:.1f} Hz")


def antialias_filter(q: int, pass_fraction: float = PASS_FRACTION,
                     stop_db: float = STOP_DB) -> np.ndarray:
    """Odd-length linear-phase FIR for decimation by ``q`` (Kaiser window).

    Pass band to ``pass_fraction / q``, stop band from ``1 / q`` of the input Nyquist.
    """
    if q < 2:
        return np.ones(1)
    width = (1.0 - pass_fraction) / q  # transition width, fraction of the input Nyquist
    numtaps, beta = scipy.signal.kaiserord(stop_db, width)
    numtaps |= 1  # odd: a whole-sample delay, removed exactly
    cutoff = (1.0 + pass_fraction) / (2.0 * q)
    return scipy.signal.firwin(numtaps, cutoff, window=("kaiser", beta))


def decimate_uniform(x: np.ndarray, q: int, h: np.ndarray | None = None) -> np.ndarray:
    """Zero-phase FIR decimation of uniformly sampled ``x`` (N, ...) along axis 0.

    Output ``k`` is the filtered value at input sample ``k q``. Memory is O(N).
    """
    x = np.asarray(x, dtype=float)
    if q == 1:
        return x.copy()
    h = antialias_filter(q) if h is None else h
    n = x.shape[0]
    delay = (h.size - 1) // 2
    # pad so that the first kept output lands on input 0: (delay + pad) % q == 0
    pad = delay + (-2 * delay) % q
    pad_end = delay + q
    if n < 2:
        return x[::q].copy()
    # odd reflection about the end samples (repeat when the series is short)
    idx_a = np.abs(np.arange(pad, 0, -1)) % (2 * (n - 1)) if n > 1 else np.zeros(pad, int)
    idx_a = np.where(idx_a > n - 1, 2 * (n - 1) - idx_a, idx_a)
    idx_b = (n - 1) - (np.arange(1, pad_end + 1) % (2 * (n - 1)))
    idx_b = np.where(idx_b < 0, -idx_b, idx_b)
    head = 2 * x[:1] - x[idx_a]
    tail = 2 * x[-1:] - x[idx_b]
    xe = np.concatenate([head, x, tail], axis=0)
    y = scipy.signal.upfirdn(h, xe, up=1, down=q, axis=0)
    first = (delay + pad) // q
    m = -(-n // q)
    return y[first:first + m]


def _steps_scatter(dt: np.ndarray, period: float) -> float:
    return float(np.std(dt) / period) if dt.size else 0.0


def decimate_imu(imu: ImuSeries, rate: float | None = None, *, vehicle=None,
                 gap_factor: float = GAP_FACTOR, max_gap: float | None = None,
                 jitter_tol: float = JITTER_TOL) -> Resampled:
    """Anti-aliased decimation of ``imu`` to (at least) ``rate`` Hz, split at gaps.

    Parameters
    ----------
    imu : raw samples (stamps may be unsorted, duplicated, jittered, with gaps).
    rate : target analysis rate (Hz); default :func:`analysis_rate` of ``vehicle``.
    vehicle : the model whose modes set the default rate (default: Table 3 SUV).
    gap_factor, max_gap : a step longer than ``gap_factor`` median periods, or than
        ``max_gap`` s when given, is a gap.
    jitter_tol : relative scatter of the steps above which a segment is regridded.

    Returns
    -------
    :class:`Resampled` with one :class:`~halfcar.sim.imu.ImuSeries` per gap-free segment
    (uniform stamps; ``meta["resample"]`` holds the record's dict) and the record.
    ``gyro`` is carried through as it is (None or NaN: an absent gyro stays absent).
    """
    if rate is None:
        target, why = analysis_rate(vehicle)
    else:
        if not (np.isfinite(rate) and rate > 0):
            raise ValueError(f"decimate_imu: rate must be finite and > 0 Hz; got {rate!r}")
        target, why = float(rate), f"requested {float(rate):g} Hz"
    n_in = len(imu)
    t_raw = imu.t
    ok = np.isfinite(t_raw) & np.all(np.isfinite(imu.accel), axis=1)
    n_nonfinite = int(n_in - ok.sum())
    d_raw = np.diff(t_raw[ok])
    n_backward = int(np.sum(d_raw < 0))
    order = np.flatnonzero(ok)[np.argsort(t_raw[ok], kind="stable")]
    t = t_raw[order]
    keep = np.concatenate([[True], np.diff(t) > 0]) if t.size else np.zeros(0, bool)
    n_dup = int(t.size - keep.sum())
    order = order[keep]
    t = t[keep]
    if t.size < 2:
        raise ValueError(f"decimate_imu: need at least 2 samples with finite stamps; got "
                         f"{t.size}")
    dt = np.diff(t)
    period = float(np.median(dt))
    # heavy stamp jitter makes long steps without any sample missing: 8 robust std above
    spread = 1.4826 * float(np.median(np.abs(dt - period)))
    # a step past either rule is a gap: max_gap can only tighten the default
    limit = max(gap_factor * period, period + 8.0 * spread)
    if max_gap is not None:
        limit = min(limit, float(max_gap))
    cut = np.flatnonzero(dt > limit)
    gaps = [Gap(float(t[i]), float(t[i + 1])) for i in cut]
    bounds = np.concatenate([[0], cut + 1, [t.size]])
    # the period is the mean step inside the gap-free segments: the median of sorted
    # jittered steps is biased low when the jitter is a good part of the period
    steps = int(np.sum(np.diff(bounds) - 1))
    if steps > 0:
        span = float(np.sum(t[bounds[1:] - 1] - t[bounds[:-1]]))
        period = span / steps if span > 0 else period
    in_rate = 1.0 / period

    # (0.1 % slack: a rate measured from jittered stamps is not exact)
    q = max(1, int(math.floor(in_rate / target * (1 + 1e-3))))
    out_rate = in_rate / q
    if q == 1:
        reason = (f"target {target:.1f} Hz ({why}); the input's {in_rate:.1f} Hz is not above "
                  "twice it: kept at the input rate (never upsampled)")
    else:
        reason = (f"target {target:.1f} Hz ({why}); input {in_rate:.1f} Hz decimated by "
                  f"{q} to {out_rate:.1f} Hz (the largest integer factor keeping at least the "
                  "target, so output instants are input instants)")
    warnings = []
    if in_rate < target * (1 - 1e-9):
        warnings.append(f"the input rate {in_rate:.1f} Hz is below the model's analysis rate "
                        f"{target:.1f} Hz: the fastest modes are poorly sampled")
    h = antialias_filter(q)
    record = ResampleRecord(in_rate, target, out_rate, q, reason, n_in, 0, n_backward, n_dup,
                            n_nonfinite, gaps, filter_taps=int(h.size) if q > 1 else 0,
                            warnings=warnings)
    has_o = imu.orientation is not None
    segments = []
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        idx = order[a:b]
        ts = t[a:b]
        acc = imu.accel[idx]
        gyr = None if imu.gyro is None else imu.gyro[idx]
        ori = imu.orientation[idx] if has_o else None
        steps = np.diff(ts)
        scatter = _steps_scatter(steps, period)
        regrid = bool(steps.size and (scatter > jitter_tol
                                      or np.max(np.abs(steps / period - 1)) > 0.5))
        if regrid:
            n_u = int(math.floor((ts[-1] - ts[0]) / period + 1e-9)) + 1
            tu = ts[0] + np.arange(n_u) * period
            acc = np.column_stack([np.interp(tu, ts, acc[:, j]) for j in range(3)])
            if gyr is not None:
                gyr = np.column_stack([np.interp(tu, ts, gyr[:, j]) for j in range(3)])
            if ori is not None:
                near = np.clip(np.searchsorted(ts, tu), 0, ts.size - 1)
                ori = ori[near]
            ts = tu
        record.regridded.append(regrid)
        record.jitter.append(scatter)
        if q > 1:
            acc = decimate_uniform(acc, q, h)
            gyr = None if gyr is None else decimate_uniform(gyr, q, h)
            ts = ts[::q]
            ori = None if ori is None else ori[::q]
        meta = dict(imu.meta)
        for k in ("stamp_ns", "bag_time_ns", "covariance", "orientation_valid"):
            meta.pop(k, None)  # per-sample arrays of the raw series no longer line up
        seg = ImuSeries(ts, acc, gyr, ori, imu.frame_id, meta)
        segments.append(seg)
    record.n_output = int(sum(len(s) for s in segments))
    for s in segments:
        s.meta["resample"] = record.to_dict()
        s.meta["rate"] = out_rate
    return Resampled(segments, record)
