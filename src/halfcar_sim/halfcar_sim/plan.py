"""What the simulator publishes, and when, without ROS.

:func:`compute_drive` runs the core once per configuration (``simulate`` then
``synthesize_imu``) and keeps every published quantity as numpy arrays on the
IMU's sample times. :class:`Pacer` maps wall-clock time to simulated time
(real time, faster, or as fast as possible) and :class:`Schedule` hands out
the samples that are due, pass after pass when the drive repeats. The node
only turns the rows into messages.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from halfcar import simulate, synthesize_imu

from .config import SimConfig


@dataclass
class Drive:
    """One pass over the road, sampled at the IMU's (jittered) sample times.

    Attributes
    ----------
    t : (N,) sample times from the start of the pass (s).
    period : time from the start of this pass to the start of the next (s):
        the number of nominal samples over the IMU rate, so a repeating
        drive keeps its sample spacing across passes.
    accel, gyro : (N, 3) IMU specific force (m/s^2, with gravity) and angular
        velocity (rad/s) in the IMU frame, noise included.
    orientation : (N, 4) IMU-to-world quaternion (x, y, z, w), or None.
    accel_cov, gyro_cov : (9,) row-major covariances (white noise variance on
        the diagonal).
    pitch, pitch_rate, pitch_acceleration : paper sign (+ nose-up), rad, rad/s,
        rad/s^2. REP-103 values are their negatives.
    heave_velocity, heave_acceleration : at the CoG, gravity excluded.
    travel, travel_rate : (N, 2) suspension extension front/rear (m, m/s;
        + extended).
    """

    t: np.ndarray
    period: float
    accel: np.ndarray
    gyro: np.ndarray
    orientation: np.ndarray | None
    accel_cov: np.ndarray
    gyro_cov: np.ndarray
    pitch: np.ndarray
    pitch_rate: np.ndarray
    pitch_acceleration: np.ndarray
    heave_velocity: np.ndarray
    heave_acceleration: np.ndarray
    travel: np.ndarray
    travel_rate: np.ndarray

    def __len__(self):
        return self.t.shape[0]

    @functools.cached_property
    def rows(self) -> dict[str, list]:
        """Every per-sample array as nested Python lists (floats), converted once.

        Message fields take Python floats; converting a whole drive at once is far
        cheaper than numpy scalar by scalar at publishing time. REP-103 signs are
        applied here: ``pitch``, ``pitch_rate`` and ``pitch_acceleration`` are
        ``-phi``, ``-phi'`` and ``-phi''``.
        """
        out = {k: getattr(self, k).tolist() for k in (
            "accel", "gyro", "heave_velocity", "heave_acceleration", "travel", "travel_rate")}
        out["pitch"] = (-self.pitch).tolist()
        out["pitch_rate"] = (-self.pitch_rate).tolist()
        out["pitch_acceleration"] = (-self.pitch_acceleration).tolist()
        out["orientation"] = None if self.orientation is None else self.orientation.tolist()
        return out


def compute_drive(cfg: SimConfig) -> Drive:
    """Simulate one pass for ``cfg`` and sample everything at the IMU times.

    Raises
    ------
    ValueError
        If the pass holds no IMU sample.
    """
    r = simulate(cfg.params, cfg.road, cfg["speed"], duration=cfg.duration,
                 rate=cfg["solver_rate"])
    rate = cfg["imu.rate"]
    imu, truth = synthesize_imu(r, rate, mount=cfg.mount, noise=cfg.noise,
                                with_orientation=cfg["imu.with_orientation"],
                                seed=cfg["noise.seed"], frame_id=cfg["imu.frame_id"])
    if len(imu) == 0:
        raise ValueError(f"one pass of {r.t[-1]:.3f} s holds no IMU sample at imu.rate {rate} Hz; "
                         "raise imu.rate or duration")
    nominal = np.arange(r.t[0], r.t[-1] + 1e-12, 1.0 / rate).size
    ts = imu.t
    p = cfg.params
    sd = r.states[0]

    def at(y):
        return np.interp(ts, r.t, y)

    lf, lr = float(p.lf), float(p.lr)
    rate_f = sd[:, 6] + lf * sd[:, 7] - sd[:, 4]
    rate_r = sd[:, 6] - lr * sd[:, 7] - sd[:, 5]
    travel = r.travel[0]
    return Drive(
        t=ts,
        period=nominal / rate,
        accel=imu.accel,
        gyro=imu.gyro,
        orientation=imu.orientation,
        accel_cov=np.diag(np.full(3, cfg.noise.accel_std ** 2)).ravel(),
        gyro_cov=np.diag(np.full(3, cfg.noise.gyro_std ** 2)).ravel(),
        pitch=truth.pitch,
        pitch_rate=truth.pitch_rate,
        pitch_acceleration=at(r.pitch_acceleration[0]),
        heave_velocity=at(r.heave_velocity[0]),
        heave_acceleration=truth.heave_acceleration,
        travel=np.stack([at(travel[:, 0]), at(travel[:, 1])], axis=-1),
        travel_rate=np.stack([at(rate_f), at(rate_r)], axis=-1),
    )


class Pacer:
    """Simulated time as a function of wall-clock time.

    ``factor`` 1 is real time, 2 twice as fast, 0 as fast as possible (the
    simulated time is then always ``inf``: everything is due).
    """

    def __init__(self, factor: float, wall: float, sim: float = 0.0):
        self._check(factor)
        self.factor = float(factor)
        self.wall_ref = float(wall)
        self.sim_ref = float(sim)

    @staticmethod
    def _check(factor):
        if not (math.isfinite(factor) and factor >= 0):
            raise ValueError(f"rate_factor must be finite and >= 0; got {factor!r}")

    def sim_time(self, wall: float) -> float:
        """Simulated time (s) due at wall-clock time ``wall`` (s); inf when running flat out."""
        if self.factor == 0:
            return math.inf
        return self.sim_ref + (wall - self.wall_ref) * self.factor

    def set_factor(self, factor: float, wall: float, sim_position: float) -> None:
        """Change the pace at ``wall`` without a jump in simulated time.

        ``sim_position`` is the simulated time reached so far (the last
        sample published); it is where a switch out of as-fast-as-possible
        mode resumes.
        """
        self._check(factor)
        now = self.sim_time(wall)
        self.sim_ref = sim_position if not math.isfinite(now) else now
        self.wall_ref = float(wall)
        self.factor = float(factor)


@dataclass(frozen=True)
class Row:
    """One due sample: row ``index`` of ``drive`` at simulated time ``sim_time``."""

    drive: Drive
    index: int
    sim_time: float
    pass_index: int


class Schedule:
    """Hands out due samples in order, over one pass or repeated passes.

    Simulated time never goes backwards: pass ``k`` starts where pass ``k-1``
    ended (its ``period``). A new drive given to :meth:`replace` starts with
    the next pass (or at once when a single run has finished).
    """

    def __init__(self, drive: Drive, repeat: bool = False):
        self.drive = drive
        self.repeat = bool(repeat)
        self.pass_index = 0
        self.pass_start = 0.0
        self.index = 0
        self.position = 0.0  # simulated time of the last sample handed out
        self._pending: Drive | None = None

    @property
    def finished(self) -> bool:
        """A single run has handed out its last sample."""
        return not self.repeat and self.index >= len(self.drive) and self._pending is None

    def replace(self, drive: Drive) -> None:
        """Hand out ``drive`` from the next pass on (at once when a single run has finished)."""
        self._pending = drive
        if not self.repeat and self.index >= len(self.drive):
            self._next_pass()

    def _next_pass(self):
        self.pass_start += self.drive.period
        self.pass_index += 1
        self.index = 0
        if self._pending is not None:
            self.drive, self._pending = self._pending, None

    def take(self, sim_now: float, limit: int) -> list[Row]:
        """Samples due by simulated time ``sim_now``, at most ``limit`` of them."""
        out: list[Row] = []
        while len(out) < limit:
            if self.index >= len(self.drive):
                if not self.repeat:
                    break
                self._next_pass()
                continue
            ts = self.pass_start + float(self.drive.t[self.index])
            if ts > sim_now:
                break
            out.append(Row(self.drive, self.index, ts, self.pass_index))
            self.position = ts
            self.index += 1
        return out

    def next_time(self) -> float:
        """Simulated time of the next sample (``inf`` when a single run is over)."""
        if self.index < len(self.drive):
            return self.pass_start + float(self.drive.t[self.index])
        if not self.repeat:
            return math.inf
        nxt = self._pending or self.drive
        return self.pass_start + self.drive.period + float(nxt.t[0])


def stamp_ns(origin_ns: int, sim_time: float) -> int:
    """Header stamp (integer nanoseconds) of a sample at ``sim_time``."""
    return int(origin_ns) + int(round(sim_time * 1e9))


def split_ns(ns: int) -> tuple[int, int]:
    """``(sec, nanosec)`` of a non-negative stamp in nanoseconds."""
    return divmod(int(ns), 1_000_000_000)
