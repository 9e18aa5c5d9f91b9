"""Changing speed: road position and longitudinal acceleration from a measured speed profile.

A real drive brakes and accelerates. From the speed a GPS or the car reports
(``geometry_msgs/TwistStamped`` on ``/speed``) this module gives the two inputs
the model needs when the speed is not constant:

* the **road position** of the front tyre, ``x_f(t) = x0 + int v dt`` -- integrated
  exactly for the speed interpolated linearly between its samples, so a
  constant speed gives ``x0 + v t`` to rounding;
* the **longitudinal acceleration** ``a_x(t) = dv/dt``, from a local quadratic
  (Savitzky-Golay) fit over ``smoothing`` seconds, because a GPS speed's raw
  differences are noise.

How a solver consumes them (the solver owns that code; nothing here simulates):

:meth:`SpeedProfile.model_inputs` returns all of them for a time grid.

* road input: ``u = halfcar.roads.profiles.wheel_inputs(road, profile.position(t, x0), wheelbase)``,
  then ``halfcar.sim.solver.simulate_inputs(params, t, u)`` -- the rear tyre sees the
  road ``wheelbase`` behind the front, i.e. ``wheelbase / v(t)`` later at the
  *current* speed, which :func:`wheel_inputs` gets right by construction;
* pitch moment: braking/driving forces act at the ground, ``h_cg`` below the CoG:
  ``M(t) = m3 a_x(t) h_cg`` on the pitch equation (paper sign, + nose-up: nose-down when
  braking, ``a_x < 0``, as :class:`halfcar.effects.library.BrakingPitch` does for a
  constant deceleration);
* accelerometer x: ``halfcar.sim.imu.synthesize_imu(..., longitudinal_acceleration=a_x)``.

The profile is a value object: it never changes the arrays it was given.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.signal

from halfcar.vehicle.params import CG_HEIGHT

#: Default span (s) of the local fit that differentiates the speed.
SMOOTHING = 1.0
#: ``smoothing="auto"``: the span is chosen so that the speed's own noise leaves at most
#: this std on the acceleration (m/s^2), within :data:`AUTO_SMOOTHING_RANGE` (s).
ACCEL_NOISE = 0.005
AUTO_SMOOTHING_RANGE = (1.0, 4.0)
#: A speed that starts or ends within this many seconds of a drive's ends still covers it.
COVER_SLACK = 1.0


def auto_smoothing(t, speed, accel_noise: float = ACCEL_NOISE,
                   span_range: tuple[float, float] = AUTO_SMOOTHING_RANGE) -> float:
    """Span (s) of the local fit that keeps the differentiated speed's noise below
    ``accel_noise`` (m/s^2), within ``span_range`` (s).

    The speed's white-noise std ``s`` comes from its second differences (robust MAD; a
    smooth speed barely has any); a least-squares slope over ``n`` samples ``dt`` apart
    has std ``s sqrt(12 / n^3) / dt``, so ``n = (12 s^2 / (dt accel_noise)^2)^(1/3)``.
    Clipped to ``span_range`` (default :data:`AUTO_SMOOTHING_RANGE`): a longer span would
    blur real braking (the estimator, which carries the braking's pitch sample by sample,
    lets a clean speed go below 1 s: the stop is a step in ``a_x``).
    """
    t = np.asarray(t, float)
    v = np.asarray(speed, float)
    lo, hi = span_range
    if t.size < 5:
        return lo
    dt = float(np.median(np.diff(t)))
    d2 = np.diff(v, 2)
    sv = 1.4826 * float(np.median(np.abs(d2 - np.median(d2)))) / np.sqrt(6.0)
    if not (dt > 0 and sv > 0):
        return lo
    n = (12.0 * sv * sv / (dt * accel_noise) ** 2) ** (1.0 / 3.0)
    return float(min(max(n * dt, lo), hi))


@dataclass(frozen=True)
class SpeedProfile:
    """A speed profile ``v(t)`` (m/s), linear between samples, held at the ends.

    Build it with :meth:`from_samples` (cleans and checks the input) or
    :meth:`constant`.
    """

    t: np.ndarray
    speed: np.ndarray
    source: str = "given"
    smoothing: float = SMOOTHING

    @classmethod
    def from_samples(cls, t, speed, *, source: str = "given",
                     smoothing: float | str = SMOOTHING) -> SpeedProfile:
        """Sort by time, drop non-finite samples and repeated stamps (first kept).

        ``smoothing="auto"`` picks the span from the speed's own noise
        (:func:`auto_smoothing`).

        Raises ValueError naming the field when fewer than one usable sample is left
        or a speed is negative.
        """
        t = np.array(t, dtype=float, copy=True).ravel()
        v = np.array(speed, dtype=float, copy=True).ravel()
        if t.shape != v.shape:
            raise ValueError(f"speed profile: t has {t.size} samples, speed has {v.size}")
        ok = np.isfinite(t) & np.isfinite(v)
        t, v = t[ok], v[ok]
        if t.size == 0:
            raise ValueError(f"speed profile ({source}): no finite samples")
        if np.any(v < 0):
            raise ValueError(f"speed profile ({source}): speed must be >= 0 m/s; got "
                             f"{float(v.min())!r} at t = {float(t[np.argmin(v)]):.3f} s")
        order = np.argsort(t, kind="stable")
        t, v = t[order], v[order]
        keep = np.concatenate([[True], np.diff(t) > 0])
        if isinstance(smoothing, str):
            if smoothing != "auto":
                raise ValueError(f"speed profile smoothing must be > 0 s or 'auto'; got "
                                 f"{smoothing!r}")
            smoothing = auto_smoothing(t[keep], v[keep])
        if not (np.isfinite(smoothing) and smoothing > 0):
            raise ValueError(f"speed profile smoothing must be > 0 s; got {smoothing!r}")
        return cls(t[keep], v[keep], source, float(smoothing))

    @classmethod
    def constant(cls, speed: float, t0: float = 0.0, t1: float = 1.0) -> SpeedProfile:
        """A constant ``speed`` (m/s) from ``t0`` to ``t1`` (s); ValueError unless finite and >
        0.
        """
        if not (np.isfinite(speed) and speed > 0):
            raise ValueError(f"speed must be finite and > 0 m/s; got {speed!r}")
        return cls(np.array([t0, t1], float), np.array([speed, speed], float), "constant")

    def __len__(self):
        return self.t.size

    def covers(self, t0: float, t1: float, slack: float = COVER_SLACK) -> bool:
        """Whether the samples span ``t0 .. t1`` (s) to within ``slack`` s at either end (what
        a drive needs to follow this speed rather than a constant one)."""
        return len(self) >= 2 and self.t[0] <= t0 + slack and self.t[-1] >= t1 - slack

    def speed_at(self, t) -> np.ndarray:
        """``v(t)`` (m/s), linear between samples, the end values held outside."""
        return np.interp(np.asarray(t, dtype=float), self.t, self.speed)

    def _knot_positions(self) -> np.ndarray:
        if self.t.size < 2:
            return np.zeros(1)
        return np.concatenate([[0.0], np.cumsum(0.5 * (self.speed[1:] + self.speed[:-1])
                                                * np.diff(self.t))])

    def position(self, t, x0: float = 0.0) -> np.ndarray:
        """Distance travelled since the first sample, plus ``x0`` (m).

        Exact integral of the piecewise-linear speed (quadratic inside a step);
        before the first and after the last sample the end speed is held.
        """
        t = np.asarray(t, dtype=float)
        X = self._knot_positions()
        tk, vk = self.t, self.speed
        if tk.size < 2:
            return x0 + vk[0] * (t - tk[0])
        i = np.clip(np.searchsorted(tk, t, side="right") - 1, 0, tk.size - 2)
        dt = t - tk[i]
        h = tk[i + 1] - tk[i]
        slope = (vk[i + 1] - vk[i]) / h
        inside = (t >= tk[0]) & (t <= tk[-1])
        x_in = X[i] + vk[i] * dt + 0.5 * slope * dt * dt
        before = vk[0] * (t - tk[0])
        after = X[-1] + vk[-1] * (t - tk[-1])
        x = np.where(inside, x_in, np.where(t < tk[0], before, after))
        return x0 + x

    def acceleration(self, t) -> np.ndarray:
        """Longitudinal acceleration ``dv/dt`` (m/s^2) at ``t``, smoothed.

        A quadratic Savitzky-Golay fit over ``smoothing`` s of the speed resampled
        at its median rate (or ``smoothing / 8`` if finer; linear in the samples); zero
        outside the samples.
        """
        t = np.asarray(t, dtype=float)
        if self.t.size < 3:
            slope = 0.0 if self.t.size < 2 else (self.speed[1] - self.speed[0]) / np.ptp(self.t)
            return np.where((t >= self.t[0]) & (t <= self.t[-1]), slope, 0.0)
        tu, a = self._smoothed_acceleration
        inside = (t >= self.t[0]) & (t <= self.t[-1])
        return np.where(inside, np.interp(t, tu, a), 0.0)

    @cached_property
    def _smoothed_acceleration(self) -> tuple[np.ndarray, np.ndarray]:
        """The grid and the smoothed ``dv/dt`` on it: computed once per profile, since a fit
        asks for the acceleration on every simulation (1572 times in one events fit)."""
        # a grid fine enough for the smoothing span (sparse samples: a fine grid of their
        # linear interpolant), never more than 2e6 points
        span = float(np.ptp(self.t))
        dt = max(min(float(np.median(np.diff(self.t))), self.smoothing / 8.0), span / 2e6)
        n = int(np.floor(span / dt)) + 1
        tu = self.t[0] + dt * np.arange(n)
        vu = np.interp(tu, self.t, self.speed)
        win = max(5, int(round(self.smoothing / dt)) | 1)
        if win > n:
            win = n if n % 2 else n - 1
        if win < 3:
            a = np.gradient(vu, dt)
        else:
            a = scipy.signal.savgol_filter(vu, win, min(2, win - 1), deriv=1, delta=dt,
                                           mode="interp")
        tu.setflags(write=False)
        a.setflags(write=False)
        return tu, a

    def time_at_position(self, x, x0: float = 0.0) -> np.ndarray:
        """First time the front tyre reaches ``x`` (inverse of :meth:`position`).

        NaN for a position never reached within the samples.
        """
        x = np.asarray(x, dtype=float) - x0
        tk = self.t
        X = self._knot_positions()
        j = np.searchsorted(X, x, side="left")
        out = np.full(x.shape, np.nan)
        ok = (j >= 1) & (j < tk.size)
        jj = np.where(ok, j, 1)
        i = jj - 1
        v0, v1 = self.speed[i], self.speed[jj]
        h = tk[jj] - tk[i]
        a = (v1 - v0) / h
        d = x - X[i]
        # solve 0.5 a s^2 + v0 s - d = 0 for s in [0, h] (stable form)
        disc = np.sqrt(np.maximum(v0 * v0 + 2 * a * d, 0.0))
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(np.abs(a) > 1e-12, 2 * d / (v0 + disc), d / np.where(v0 > 0, v0, np.nan))
        out = np.where(ok, tk[i] + s, out)
        out = np.where(x == X[0], tk[0], out)
        return out

    def model_inputs(self, road, t, wheelbase: float, x0: float = 0.0) -> dict:
        """Everything a solver needs for a drive at this changing speed, on times ``t``.

        Returns ``front_position`` (N,) m, ``u`` (N, 2) road height under the front and
        rear tyre (for :func:`halfcar.sim.solver.simulate_inputs`), ``longitudinal_acceleration``
        (N,) m/s^2 (pitch moment ``m3 a_x h_cg``, nose-down when braking; accelerometer x)
        and ``speed`` (N,) m/s.
        """
        from halfcar.roads.profiles import wheel_inputs

        t = np.asarray(t, dtype=float)
        xf = self.position(t, x0)
        return {"front_position": xf, "u": wheel_inputs(road, xf, wheelbase),
                "longitudinal_acceleration": self.acceleration(t), "speed": self.speed_at(t)}

    def to_dict(self) -> dict:
        """Source, span (s), speed range (m/s) and smoothing (s) of the profile, as plain data."""
        return {"source": self.source, "n_samples": int(self.t.size),
                "t_start_s": float(self.t[0]), "t_end_s": float(self.t[-1]),
                "speed_min_mps": float(self.speed.min()),
                "speed_max_mps": float(self.speed.max()), "smoothing_s": self.smoothing}


def read_speed_profile(path, topic: str | None = None, *, offset_ns: int = 0,
                       smoothing: float | str = "auto") -> SpeedProfile | None:
    """The bag's speed as a :class:`SpeedProfile`, or None when it has no speed topic.

    The bag is read by :func:`halfcar.io.bag_read.read_speed`, the one speed reader:
    ``geometry_msgs/msg/TwistStamped`` or ``nav_msgs/msg/Odometry`` on ``topic`` (default:
    ``/speed``, else the only such topic outside ``/truth``), speed = ``twist.linear.x``, the
    forward speed. Times are ``header.stamp`` minus ``offset_ns`` (pass the IMU's
    ``meta["time_offset_ns"]`` so both share a clock). A named topic that is missing or of
    another type raises; with ``topic=None`` no (or no single) speed topic gives None.
    ``smoothing`` (s, or "auto": from the speed's own noise) spans the local fit that
    differentiates it.
    """
    from halfcar.io.bag_format import SPEED_TOPIC, SPEED_TYPES, BagError
    from halfcar.io.bag_read import _resolve_typed, read_speed

    try:
        conn, _ = _resolve_typed(path, topic, SPEED_TYPES, "speed", SPEED_TOPIC)
    except BagError:
        if topic is not None:
            raise
        return None
    sp = read_speed(path, conn.name, offset_ns=offset_ns)
    if len(sp) == 0:
        return None
    return SpeedProfile.from_samples(sp.t, np.abs(sp.speed),
                                     source=f"{conn.name} ({sp.meta['msgtype']})",
                                     smoothing=smoothing)


# -- the measured speed as an input of the model ------------------------------------------

def speed_effect(profile: SpeedProfile, t0: float, v_ref: float, h_cg: float = CG_HEIGHT):
    """The measured speed as an effect of the model (:mod:`halfcar.effects` hooks).

    Simulation time ``t`` is the recording's ``t0 + t`` (the aligned simulation of a drive
    with a speed profile starts with its first sample). The front tyre moves by the
    profile's integral, the body feels the pitch moment ``m3 a_x h_cg`` of the smoothed
    longitudinal acceleration ``a_x`` and the accelerometer's x axis reads ``a_x``. The
    simulation speed passed to the hooks over ``v_ref`` (the drive's nominal speed) scales
    the profile: the ``speed_scale`` nuisance scales the measured speed. Returns an
    instance of a class made for this profile (so that batched copies keep it); it is not
    in the effect registry (the diagnosis never proposes it).
    """
    from halfcar.effects import Effect, EffectParameter

    if not (np.isfinite(v_ref) and v_ref > 0):
        raise ValueError(f"speed effect: v_ref must be > 0 m/s; got {v_ref!r}")

    class MeasuredSpeed(Effect):
        """The measured speed profile: road position, pitch moment and accelerometer x."""

        name = "measured_speed"
        # the speed at the first sample has been changing for a while: start in equilibrium
        starts_in_equilibrium = True
        parameters = {"h_cg": EffectParameter(float(h_cg), 0.0, 1.5, "m",
                                              "CoG height above the ground", fit=False)}

        def _scale(self, speed):
            return np.asarray(speed, dtype=float) / v_ref

        def front_position(self, ctx, t, x0, speed):
            t = np.asarray(t, dtype=float)
            travelled = profile.position(t + t0) - profile.position(np.array(t0))
            return x0 + self._scale(speed) * travelled[None, :]

        def longitudinal_acceleration(self, ctx, t, x0, speed):
            # a recording runs a little past its last speed fix: the acceleration there is
            # the last one estimated (zero outside the samples would be a step)
            t = np.clip(np.asarray(t, dtype=float) + t0, profile.t[0], profile.t[-1])
            return self._scale(speed) * profile.acceleration(t)[None, :]

        def external_force(self, ctx, t, u, udot):
            a = self.longitudinal_acceleration(ctx, t, 0.0, ctx.speed)
            a = np.broadcast_to(a, (ctx.batch, np.size(t)))
            F = np.zeros(a.shape + (4,))
            F[..., 3] = ctx.p["m3"] * a * ctx.v["h_cg"]
            return F

    MeasuredSpeed.profile, MeasuredSpeed.t0, MeasuredSpeed.v_ref = profile, float(t0), v_ref
    return MeasuredSpeed()
