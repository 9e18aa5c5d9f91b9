"""What the estimator node does with each message, without ROS.

:class:`EstimatorPipeline` owns the core :class:`~halfcar.estimation.PitchEstimator`,
the optional start-up mount calibration and the input statistics the node
reports on ``/diagnostics`` (:class:`InputMonitor`). The node only converts
messages to arrays, calls :meth:`EstimatorPipeline.process` and publishes.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from halfcar.estimation import Estimate, Flags, calibrate_mount, make_estimator, to_rep103
from halfcar.sim.imu import ImuSeries

from . import config as cfgmod

OK, WARN, ERROR = 0, 1, 2  # diagnostic_msgs/DiagnosticStatus levels


@dataclass
class Output:
    """One processed sample: the estimate plus the vehicle-frame inputs for ``imu/data``."""

    estimate: Estimate
    accel: np.ndarray | None  # vehicle-frame specific force (m/s^2); None if rejected
    gyro: np.ndarray | None  # vehicle-frame rates, bias-corrected on x and y (rad/s)


class InputMonitor:
    """Input accounting over the current diagnostics period and in total.

    The expected rate is a parameter (``expected_rate``) or learned: the median
    step of the first :data:`LEARN_SAMPLES` stamps. Against it every step of the
    stamps is classified: a step longer than 1.5 expected periods is a *gap* and
    hides ``round(step * rate) - 1`` *lost* samples; one shorter than half a period
    is part of a *burst* (samples delivered late, then together). ``lost`` counts
    samples the sender stamped but we never received -- dropped by DDS, by a full
    queue or by the sender -- so a stream reaching us 14 % of the time reports it.
    """

    LEARN_SAMPLES = 50

    def __init__(self, expected_rate: float = 0.0):
        self.expected_rate = float(expected_rate)
        self._learn: list[float] = []
        self._learned = None
        self.received = 0
        self.max_processing = 0.0
        self.total = {"gaps": 0, "bursts": 0, "lost": 0}
        self._t_prev = None
        self.first_stamp = None  # the first finite stamp received (s)
        self.reset_period()

    def reset_period(self):
        self._n = 0
        self._t_first = None
        self._t_last = None
        self._proc_sum = 0.0
        self._proc_max = 0.0
        self._lat = []
        self.period = {"gaps": 0, "bursts": 0, "lost": 0}

    @property
    def rate_hz(self) -> float:
        """The expected rate (given or learned; nan while learning)."""
        if self.expected_rate > 0:
            return self.expected_rate
        if len(self._learn) >= self.LEARN_SAMPLES:
            if self._learned is None:  # once: a median per sample cost more than the filter
                self._learned = 1.0 / float(np.median(self._learn))
            return self._learned
        return float("nan")

    def _count(self, key, n=1):
        self.period[key] += n
        self.total[key] += n

    def latency(self, seconds: float) -> None:
        """One message's time from its callback's start to its outputs' publication."""
        if len(self._lat) < 100_000:
            self._lat.append(seconds)

    def sample(self, t: float, processing_s: float):
        self.received += 1
        self._n += 1
        if math.isfinite(t):
            if self._t_first is None:
                self._t_first = t
                if self.first_stamp is None:
                    self.first_stamp = t
            self._t_last = t
            if self._t_prev is not None and t > self._t_prev:
                dt = t - self._t_prev
                if self.expected_rate <= 0 and len(self._learn) < self.LEARN_SAMPLES:
                    self._learn.append(dt)
                rate = self.rate_hz
                if math.isfinite(rate):
                    if dt * rate > 1.5:
                        self._count("gaps")
                        self._count("lost", int(round(dt * rate)) - 1)
                    elif dt * rate < 0.5:
                        self._count("bursts")
            if self._t_prev is None or t > self._t_prev:
                self._t_prev = t
        self._proc_sum += processing_s
        self._proc_max = max(self._proc_max, processing_s)
        self.max_processing = max(self.max_processing, processing_s)

    @property
    def rate(self) -> float:
        """Input rate (Hz) from the stamps received this period (nan if fewer than 2)."""
        if self._n < 2 or self._t_first is None or self._t_last <= self._t_first:
            return float("nan")
        return (self._n - 1) / (self._t_last - self._t_first)

    def period_summary(self) -> dict:
        n = max(self._n, 1)
        expected = self._n + self.period["lost"]
        out = {"messages": self._n, "input_rate_hz": self.rate,
               "expected_rate_hz": self.rate_hz,
               "period_gaps": self.period["gaps"], "period_bursts": self.period["bursts"],
               "period_lost": self.period["lost"],
               "period_lost_fraction": self.period["lost"] / expected if expected else 0.0,
               "total_lost": self.total["lost"], "total_input_gaps": self.total["gaps"],
               # What no stamp can reveal: samples before the first and after the last one.
               "first_stamp_s": self.first_stamp, "last_stamp_s": self._t_prev,
               "total_bursts": self.total["bursts"],
               "processing_mean_us": 1e6 * self._proc_sum / n,
               "processing_max_us": 1e6 * self._proc_max}
        if self._lat:
            lat = np.asarray(self._lat)
            out["latency_median_ms"] = 1e3 * float(np.median(lat))
            out["latency_p99_ms"] = 1e3 * float(np.percentile(lat, 99))
        return out


class EstimatorPipeline:
    """Messages in (as arrays), estimates out; the node's whole behaviour without ROS.

    Parameters
    ----------
    values : node parameter values (validated with :func:`halfcar_estimator.config.build`).
    """

    def __init__(self, values: Mapping[str, object] | None = None):
        self.cfg = cfgmod.build(values or {})
        self.estimator = make_estimator(
            self.cfg["filter"], vehicle=self.cfg.vehicle, config=self.cfg.filter_config,
            mount=self.cfg.mount, position=self.cfg.position, convention=self.cfg["convention"])
        self.monitor = InputMonitor(self.cfg["expected_rate"])
        self.speed = None
        self.calibration = None
        self.tf_mount = None  # an ImuMount from TF (base_link -> the IMU's frame), once found
        self._buffer = [] if self.cfg["mount.calibrate"] > 0 else None
        self._last_stats = self.estimator.stats.as_dict()

    @property
    def calibrating(self) -> bool:
        return self._buffer is not None

    def update_values(self, changes: Mapping[str, object]) -> None:
        """Apply validated parameter changes to the running filter (its state is kept)."""
        new = cfgmod.build({**self.cfg.values, **changes})
        old = self.cfg
        self.cfg = new
        if any(old[k] != new[k] for k in cfgmod.FILTER_PARAMS):
            self.estimator.set_config(new.filter_config)
        if old["expected_rate"] != new["expected_rate"]:
            self.monitor.expected_rate = new["expected_rate"]
        if any(old[k] != new[k] for k in ("mount.roll", "mount.pitch", "mount.yaw")):
            self.estimator.set_mount(self._mount())
        self.estimator.convention = new["convention"]

    def set_tf_mount(self, mount) -> None:
        """Use the mount looked up from TF (an :class:`~halfcar.sim.imu.ImuMount`, e.g. from
        :func:`halfcar.estimation.mount_from_transform`) instead of the ``mount.*``
        parameters: its rotation, and for the model filter its lever arm (which then
        replaces ``lever_arm.*``). A start-up calibration still overrides the rotation."""
        self.tf_mount = mount
        if self.calibration is None:
            if hasattr(self.estimator, "position"):  # the model filter: rotation and lever arm
                self.estimator.set_mount(mount.rotation, mount.position)
            else:
                self.estimator.set_mount(mount.rotation)

    def _mount(self) -> Rotation:
        if self.calibration is None:
            return self.cfg.mount if self.tf_mount is None else self.tf_mount.rotation
        return Rotation.from_euler("z", self.cfg["mount.yaw"]) * self.calibration.rotation

    def process(self, t, accel, gyro, orientation=None) -> list[Output]:
        """Fuse one sample; returns the outputs now due (none while calibrating,
        the whole buffer when the calibration completes, otherwise one)."""
        start = time.perf_counter()
        if not self.cfg["use_orientation"]:
            orientation = None
        if self._buffer is not None:
            out = self._calibrate_step(t, accel, gyro, orientation)
        else:
            out = [self._one(t, accel, gyro, orientation)]
        self.monitor.sample(float(t), time.perf_counter() - start)
        return out

    def set_speed(self, speed: float) -> None:
        """The latest vehicle speed (m/s) from the speed input; used from the next sample."""
        self.speed = abs(float(speed)) if math.isfinite(speed) else None

    def _one(self, t, accel, gyro, orientation) -> Output:
        est = self.estimator.update(t, accel, gyro, orientation, speed=self.speed)
        if est.flags & Flags.REJECTED:
            return Output(est, None, None)
        a, g = self.estimator.vehicle_accel, self.estimator.vehicle_gyro
        bx, by = est.gyro_bias
        return Output(est, a, np.array([g[0] - bx, g[1] - by, g[2]]))

    def _calibrate_step(self, t, accel, gyro, orientation) -> list[Output]:
        self._buffer.append((float(t), np.asarray(accel, float), np.asarray(gyro, float),
                             None if orientation is None else np.asarray(orientation, float)))
        ts = [b[0] for b in self._buffer if math.isfinite(b[0])]
        if not ts or max(ts) - min(ts) < self.cfg["mount.calibrate"]:
            return []
        buf, self._buffer = self._buffer, None
        t_arr = np.array([b[0] for b in buf])
        a_arr = np.array([b[1] for b in buf])
        g_arr = np.array([b[2] for b in buf])
        a_si, g_si = to_rep103(a_arr, g_arr, self.cfg["convention"])
        self.calibration = calibrate_mount(ImuSeries(t_arr, a_si, g_si), forward="x")
        self.estimator.set_mount(self._mount())
        return [self._one(*b) for b in buf]

    # -- diagnostics -------------------------------------------------------------------
    def diagnostics(self) -> tuple[int, str, dict]:
        """(level, message, key-values) for the period since the last call; starts a new one."""
        stats = self.estimator.stats.as_dict()
        period = self.monitor.period_summary()
        delta = {k: stats[k] - self._last_stats.get(k, 0) for k in
                 ("nonfinite", "duplicate", "out_of_order", "clock_resets", "gaps",
                  "accel_rejected", "tilt_resets")}
        self._last_stats = stats
        self.monitor.reset_period()
        level, msg = OK, "estimating"
        problems = [f"{v} {k.replace('_', ' ')}" for k, v in delta.items() if v]
        lost, frac = period["period_lost"], period["period_lost_fraction"]
        if lost:
            problems.insert(0, f"{lost} input samples lost ({100 * frac:.1f} % of "
                            f"{period['expected_rate_hz']:.4g} Hz)")
        if self.calibrating:
            msg = "calibrating the mount"
        elif period["messages"] == 0:
            level, msg = WARN, "no input"
        if problems:
            level, msg = WARN, "in the last period: " + ", ".join(problems)
        if frac > self.cfg["lost_error"] or (period["messages"] == 0 and self.monitor.received):
            level = ERROR
            if period["messages"] == 0:
                msg = "input stopped"
        elif frac <= self.cfg["lost_warn"] and not any(delta.values()) and period["messages"]:
            level = OK
        values = {**{f"total_{k}": v for k, v in stats.items()}, **period,
                  "period_rejected": (delta["nonfinite"] + delta["duplicate"]
                                      + delta["out_of_order"]),
                  "max_gap_s": stats["max_dt"],
                  "processing_max_us_ever": 1e6 * self.monitor.max_processing,
                  "calibrating": self.calibrating}
        if self.calibration is not None:
            values["mount_rpy_rad"] = " ".join(f"{a:.5f}" for a in self._mount().as_euler("xyz"))
        last = self.estimator.last
        if last is not None and not (last.flags & Flags.REJECTED):
            values["gyro_bias_x"], values["gyro_bias_y"] = last.gyro_bias
        values["filter"] = self.cfg["filter"]
        if self.speed is not None:
            values["speed_mps"] = self.speed
        return level, msg, values
