"""The IMU's own signal chain: what the chip does between the body's motion and the stamps.

A phone IMU does not point-sample the continuous motion. Its chip low-passes
the signal (a 2nd-order, Butterworth-like filter near 20 Hz is typical), the
driver stamps the samples a little late, the orientation it fuses lags the
motion, and the axes carry a bias and (for the accelerometer) a scale error.
:class:`SensorChain` holds those properties and :func:`sense` applies them to
the model's continuous body signals (simulated on the solver's fine grid):

1. causal low-pass on the fine grid (``scipy.signal`` Butterworth sections,
   started in steady state: the chip has been running at rest before the
   recording);
2. point sampling at the stamps, shifted by the stamp latency (the value
   stamped ``t`` was measured at ``t - latency``);
3. accelerometer scale, then the biases.

The chain is applied on the measurement side only (after
:func:`halfcar.sim.effects_sim.observe`), never inside the solvers, so a sensor
property can never be mistaken for a road or tyre effect: the fit and the
diagnosis carry the unknown cutoff as a bounded nuisance (``sensor_cutoff``,
fitted in log space, counted in the information criterion).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace

import numpy as np
import scipy.signal

#: Bounds (Hz) of the low-pass cutoff when it is estimated as a nuisance (log space).
#: Bound of a phone accelerometer's per-axis scale error (gain), +-5 %: a few times a phone's
#: (the independent generator's is 1 %). The fit's ``accel_gain`` nuisance and the model
#: filter's ``accel_gain_x`` state both stay within it.
ACCEL_GAIN_BOUND = 0.05
CUTOFF_BOUNDS = (2.0, 200.0)
#: Starting value of an estimated cutoff (Hz): the typical phone IMU.
CUTOFF_START = 25.0
#: A filter whose cutoff is at or above this fraction of the fine grid's rate is not applied
#: (the grid cannot represent it; the chain is then transparent at every frequency it resolves).
_MAX_CUTOFF_FRACTION = 0.45


class SensorError(ValueError):
    """A sensor-chain property is invalid; the message names the field and the value."""


def _vec3(value, name):
    v = np.broadcast_to(np.asarray(value, float), (3,))
    if not np.all(np.isfinite(v)):
        raise SensorError(f"SensorChain.{name} must be finite; got {value!r}")
    return tuple(float(x) for x in v)


@dataclass(frozen=True)
class SensorChain:
    """What the IMU chip and its driver do to the motion (immutable).

    Attributes
    ----------
    cutoff_hz : internal low-pass cutoff (Hz); None: no low-pass (ideal point sampling).
    order : low-pass order (Butterworth; 2 is typical of phone IMUs).
    latency : constant stamp latency (s): the sample stamped ``t`` was measured at
        ``t - latency``.
    fusion_lag : time constant (s) of the first-order lag of the fused orientation
        (the phone's attitude filter); 0: none.
    accel_bias, gyro_bias : constant offsets per axis (m/s^2, rad/s), in the IMU frame.
    accel_scale : accelerometer scale factor per axis (1: exact).
    """

    cutoff_hz: float | None = None
    order: int = 2
    latency: float = 0.0
    fusion_lag: float = 0.0
    accel_bias: tuple = (0.0, 0.0, 0.0)
    gyro_bias: tuple = (0.0, 0.0, 0.0)
    accel_scale: tuple = (1.0, 1.0, 1.0)

    def __post_init__(self):
        if self.cutoff_hz is not None:
            c = float(self.cutoff_hz)
            if not (math.isfinite(c) and c > 0):
                raise SensorError(f"SensorChain.cutoff_hz must be > 0 Hz or None; "
                                  f"got {self.cutoff_hz!r}")
            object.__setattr__(self, "cutoff_hz", c)
        if isinstance(self.order, bool) or int(self.order) != self.order or not \
                1 <= int(self.order) <= 8:
            raise SensorError(f"SensorChain.order must be an integer in 1..8; got {self.order!r}")
        object.__setattr__(self, "order", int(self.order))
        for name in ("latency", "fusion_lag"):
            v = float(getattr(self, name))
            if not math.isfinite(v) or (name == "fusion_lag" and v < 0):
                raise SensorError(f"SensorChain.{name} must be finite"
                                  f"{' and >= 0' if name == 'fusion_lag' else ''} s; "
                                  f"got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)
        for name in ("accel_bias", "gyro_bias", "accel_scale"):
            object.__setattr__(self, name, _vec3(getattr(self, name), name))
        if any(s <= 0 for s in self.accel_scale):
            raise SensorError(f"SensorChain.accel_scale must be > 0; got {self.accel_scale!r}")

    @property
    def ideal(self) -> bool:
        """True when the chain changes nothing (point sampling, no bias, no lag)."""
        return self == SensorChain()

    def with_values(self, **values) -> SensorChain:
        """A new chain with some fields changed (this one is not altered)."""
        return replace(self, **values)

    def to_dict(self) -> dict:
        """The chain's filter, latency (s), lag (s), biases and scale factors as plain data."""
        return {"cutoff_hz": self.cutoff_hz, "order": self.order, "latency_s": self.latency,
                "fusion_lag_s": self.fusion_lag, "accel_bias": list(self.accel_bias),
                "gyro_bias": list(self.gyro_bias), "accel_scale": list(self.accel_scale)}

    def describe(self) -> str:
        """One line: the low-pass (order, cut-off Hz), latency and fusion lag (ms)."""
        lp = (f"{self.order}-order low-pass at {self.cutoff_hz:g} Hz" if self.cutoff_hz
              else "no low-pass")
        return f"{lp}, latency {1e3 * self.latency:g} ms, fusion lag {1e3 * self.fusion_lag:g} ms"


#: A typical phone IMU: 2nd-order low-pass near 20 Hz, a few ms of stamp latency and a
#: fused orientation lagging by ~50 ms.
PHONE_SENSOR = SensorChain(cutoff_hz=20.0, order=2, latency=0.005, fusion_lag=0.05)


@functools.lru_cache(maxsize=256)
def _design(cutoff_hz: float, order: int, fs: float):
    """Butterworth sections and their unit-step steady state (cached: fits reuse a cutoff)."""
    sos = scipy.signal.butter(order, cutoff_hz, btype="low", fs=fs, output="sos")
    zi = scipy.signal.sosfilt_zi(sos)
    return sos, zi


def lowpass(x, fs: float, cutoff_hz: float | None, order: int = 2, axis: int = -1):
    """Causal Butterworth low-pass of ``x`` sampled at ``fs`` along ``axis``.

    Started in steady state at the first sample (the sensor has been running at rest
    before the series starts). A cutoff of None, or at/above 0.45 ``fs``, returns ``x``.
    """
    x = np.asarray(x, float)
    if cutoff_hz is None or cutoff_hz >= _MAX_CUTOFF_FRACTION * fs or x.shape[axis] < 2:
        return x
    sos, zi = _design(float(cutoff_hz), int(order), float(fs))  # zi: (sections, 2), unit step
    sos = sos.copy()  # sosfilt needs a writable buffer; the cached design stays intact
    x0 = np.take(x, [0], axis=axis)
    # zi broadcasts to (sections, ..., 2, ...) with the filtered axis replaced by 2
    shape = [1] * x.ndim
    shape[axis] = 2
    zi_full = zi.reshape((zi.shape[0], *shape)) * x0[None]
    y, _ = scipy.signal.sosfilt(sos, x, axis=axis, zi=zi_full)
    return y


def first_order_lag(x, fs: float, tau: float, axis: int = -1):
    """Causal first-order lag ``1 / (tau s + 1)`` of ``x`` (bilinear), started in steady state."""
    x = np.asarray(x, float)
    if tau <= 0 or x.shape[axis] < 2:
        return x
    b, a = scipy.signal.bilinear([1.0], [tau, 1.0], fs=fs)
    zi = scipy.signal.lfilter_zi(b, a)
    x0 = np.take(x, [0], axis=axis)
    y, _ = scipy.signal.lfilter(b, a, x, axis=axis, zi=zi[0] * x0)
    return y


def grid_rate(t) -> float:
    """Rate (Hz) of a uniform fine grid (the solver's output times)."""
    t = np.asarray(t, float)
    if t.size < 2:
        return float("inf")
    # A fit asks this of the same simulated grid (and its prefixes) thousands of times; the
    # median of the steps costs more than the filter. Kept by the memory the times occupy
    # (the array is held, so no other array can take that memory while it is kept) and
    # checked against three of its values; anything else is computed.
    key = (t.__array_interface__["data"][0], t.size, t.strides)
    hit = _GRID_RATES.get(key)
    if hit is not None and hit[1] == (t[0], t[1], t[-1]):
        return hit[2]
    fs = float(1.0 / np.median(np.diff(t)))
    if len(_GRID_RATES) >= 64:
        try:  # the oldest out (another thread may have taken it already)
            _GRID_RATES.pop(next(iter(_GRID_RATES)), None)
        except (StopIteration, RuntimeError):
            pass
    _GRID_RATES[key] = (t, (t[0], t[1], t[-1]), fs)
    return fs


#: grid_rate's memo: (data address, size, strides) -> (the times, three of them, rate).
_GRID_RATES: dict = {}


def filter_signals(t, signals: dict, chain: SensorChain, cutoff_hz=None) -> dict:
    """Low-pass every signal of ``signals`` (name -> (N, ...) on the uniform grid ``t``).

    ``cutoff_hz`` overrides the chain's (a fitted nuisance). Time is axis 0.
    """
    fc = chain.cutoff_hz if cutoff_hz is None else float(cutoff_hz)
    if fc is None:
        return dict(signals)
    fs = grid_rate(t)
    return {k: lowpass(v, fs, fc, chain.order, axis=0) for k, v in signals.items()}


def sample(t, x, stamps, chain: SensorChain, latency=None):
    """Point-sample ``x`` (on grid ``t``, time on axis 0) at ``stamps - latency``.

    Times before the grid see its first value (the body at rest), times after it the last.
    """
    lat = chain.latency if latency is None else float(latency)
    tau = np.asarray(stamps, float) - lat
    x = np.asarray(x, float)
    if x.ndim == 1:
        return np.interp(tau, t, x)
    return np.stack([np.interp(tau, t, x[:, j]) for j in range(x.shape[1])], axis=1)


def sense(t, accel, gyro, stamps, chain: SensorChain, *, orientation=None, cutoff_hz=None):
    """What the IMU reports at ``stamps`` for body signals on the fine uniform grid ``t``.

    Parameters
    ----------
    t : (N,) uniform fine grid (s), the clock of ``stamps``.
    accel, gyro : (N, 3) noiseless specific force and angular rate in the IMU frame.
    stamps : (M,) the sample stamps the sensor reports.
    chain : the sensor chain.
    orientation : optional (N, 4) quaternions (x, y, z, w); returned lagged by
        ``chain.fusion_lag`` and sampled (no low-pass: the fusion filter replaces it).
    cutoff_hz : overrides ``chain.cutoff_hz``.

    Returns
    -------
    (accel, gyro, orientation) at the stamps; orientation is None when not given.
    """
    sig = filter_signals(t, {"accel": accel, "gyro": gyro}, chain, cutoff_hz)
    acc = sample(t, sig["accel"], stamps, chain) * np.asarray(chain.accel_scale) \
        + np.asarray(chain.accel_bias)
    gyr = sample(t, sig["gyro"], stamps, chain) + np.asarray(chain.gyro_bias)
    q = None
    if orientation is not None:
        from scipy.spatial.transform import Rotation

        rot = Rotation.from_quat(np.asarray(orientation, float))
        ref = rot[0]
        rv = (ref.inv() * rot).as_rotvec()  # small about the start: a lag per component is fine
        rv = first_order_lag(rv, grid_rate(t), chain.fusion_lag, axis=0)
        rv = sample(t, rv, stamps, chain)
        q = (ref * Rotation.from_rotvec(rv)).as_quat()
    return acc, gyr, q


def sensor_from_dict(data, where: str = "imu.sensor") -> SensorChain:
    """A :class:`SensorChain` from the scenario's ``imu.sensor`` mapping (see docs/scenario.md).

    Keys: ``cutoff_hz`` (number or null), ``order``, ``latency_s``, ``fusion_lag_s``,
    ``accel_bias``, ``gyro_bias`` (3 numbers), ``accel_scale`` (number or 3 numbers).
    """
    allowed = {"cutoff_hz", "order", "latency_s", "fusion_lag_s", "accel_bias", "gyro_bias",
               "accel_scale"}
    if not isinstance(data, dict):
        raise SensorError(f"{where}: must be a mapping; got {data!r}")
    unknown = sorted(set(map(str, data)) - allowed)
    if unknown:
        raise SensorError(f"{where}.{unknown[0]}: unknown key; allowed here: {sorted(allowed)}")
    kw = {}
    names = {"latency_s": "latency", "fusion_lag_s": "fusion_lag"}
    for k, v in data.items():
        if k == "order":
            if isinstance(v, bool) or not isinstance(v, int):
                raise SensorError(f"{where}.order: must be an integer; got {v!r}")
        elif k == "cutoff_hz" and v is None:
            pass
        elif isinstance(v, (list, tuple)):
            if len(v) != 3 or any(isinstance(x, bool) or not isinstance(x, (int, float))
                                  for x in v):
                raise SensorError(f"{where}.{k}: must be a list of 3 numbers; got {v!r}")
        elif isinstance(v, bool) or not isinstance(v, (int, float)):
            raise SensorError(f"{where}.{k}: must be a number; got {v!r}")
        kw[names.get(k, k)] = v
    try:
        return SensorChain(**kw)
    except SensorError as exc:
        raise SensorError(f"{where}: {exc}") from None


__all__ = ["CUTOFF_BOUNDS", "CUTOFF_START", "PHONE_SENSOR", "SensorChain", "SensorError",
           "filter_signals", "first_order_lag", "lowpass", "sample", "sense",
           "sensor_from_dict"]
