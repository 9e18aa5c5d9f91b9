"""A model filter that checks itself: the half car when it explains the data, else the
kinematic filter, and a flag saying which.

:class:`CheckedEstimator` runs :class:`~halfcar.estimation.ModelEstimator` and
:class:`~halfcar.estimation.PitchEstimator` side by side on every sample and watches two
windowed statistics (over ``window`` s):

* the model filter's normalised innovation squared (:attr:`ModelEstimator.consistency`,
  1 when the model explains the accelerometer and gyro);
* the two filters' pitch disagreement ``(p_model - p_kin)^2 / (var_model + var_kin +
  floor^2)``, 1 when they agree within their covariances.

The model wins where it is right (a bump at 10 Hz: its dynamics bridge the samples), the
kinematic filter needs no vehicle. A wrong car, mount or manoeuvre shows in one statistic
or the other within a window: the output is then the kinematic filter's, flagged
``MODEL_DISAGREES | FALLBACK``, until both statistics have stayed under half their limits
for ``hold`` s. So a user given the model filter is never left with a degree-sized error
it did not flag, and with a generic (or no) vehicle never worse than the kinematic filter
for long.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from halfcar.estimation.model_filter import ModelEstimate, ModelEstimator, ModelFilterConfig
from halfcar.estimation.pitch_filter import EstimatorConfig, Flags, PitchEstimator, _CheckedConfig
from halfcar.sim.imu import ImuSeries

_F_DISAGREE, _F_FALLBACK, _F_REJECTED, _F_TILTED = (
    int(Flags.MODEL_DISAGREES), int(Flags.FALLBACK), int(Flags.REJECTED), int(Flags.TILTED))


@dataclass(frozen=True)
class CheckConfig(_CheckedConfig):
    """When :class:`CheckedEstimator` stops trusting the model.

    Attributes
    ----------
    nis_limit : the model's windowed NIS over its expectation above which it disagrees.
    disagreement_limit : the windowed normalised pitch disagreement of the two filters
        above which the model disagrees (chi-square, 1 dof: 1 when consistent).
    pitch_floor : pitch difference (rad) the disagreement never calls significant
        (the two filters' errors are correlated: both see the same samples).
    window : averaging time of the disagreement (s), at least ``min_samples`` samples.
    min_samples : the fewest samples the disagreement is averaged over (a 10 Hz phone:
        2 s; a 400 Hz IMU: ``window``).
    hold : time both statistics must stay under half their limits before the model's
        output is used again (s).
    tilt_limit : a pitch whose average over ``tilt_window`` exceeds this (rad) is flagged
        ``TILTED``: a car's suspension pitches it a fraction of a degree, so a static
        degree is a road grade or a mount that was not levelled -- the accelerometer cannot
        tell which, and neither filter can fix it (ambiguous; level the mount).
    tilt_window : averaging time of that pitch (s).
    shift_limit : a step of the levelled gravity direction (its 0.3 s average against its
        3 s average before) beyond this (rad), held for ``shift_confirm`` s, is a mount that
        moved: the mount is levelled again on the new direction (its yaw kept), both filters
        restart, flag ``MOUNT_SHIFT``. A grade comes in over metres, a bump passes within
        a second; a braking onset without the speed given looks the same (ambiguous: give
        the speed). 0 turns the detection off.
    shift_confirm : how long the step must hold (s).
    relevel_std : the re-levelled mount's pitch/roll uncertainty wanted (rad): the new gravity
        direction is the mean of every sample since the step (in the IMU frame, the known
        acceleration taken out), its doubt the samples' scatter over the root of their
        effective number (lag-1 autocorrelation: a rocking body's samples are not
        independent). At the confirmation the mount is levelled on what there is; the mean
        then keeps growing, and refines the mount (the filters' states kept) until its
        doubt is under this, or ``relevel_max`` s after the step. At 10 Hz the 0.3 s average
        used before was 3 samples: 0.1 deg off.
    relevel_max : the longest the re-levelling averages (s).
    still_rate : the re-levelling averages only samples whose rotation rate is under this
        (rad/s; :func:`~halfcar.estimation.still_mask`'s default): at 100 Hz the mean over
        the rear wheel's bump was 0.15 deg off.
    spread_share : the published pitch variance is the filter's own plus this share of the
        two filters' squared pitch difference less their two variances, averaged over
        ``window``: that excess samples the error neither covariance holds (a model or
        sensor chain that is not quite the data's), so the 95 % band keeps its promise (on
        the independent drives at 100-400 Hz it held the truth 7-70 % of the time without
        this). The kinematic filter's output takes all of it; the model's the part its
        own windowed NIS says it does not explain (``consistency - 1``, within 0-1): a
        kinematic filter that is overconfident does not widen a model that is right.
    spread_by_nis : False: the model's output takes all of the excess too (wider bands:
        on the braking drives at 100-400 Hz, where the model is wrong and its NIS does
        not show it, its band held the truth 53 % of the time instead of 25 %; on the
        nominal ones 100 % instead of 99.6 %).
    disagreement_nis : the disagreement alone falls back only while the model's windowed
        NIS over its expectation exceeds this (0, default: always). The disagreement
        cannot tell which filter is wrong: on the lever-arm drive at 10 Hz the kinematic
        filter (no lever arm) was the wrong one, and 2 kept the model (0.084 -> 0.029 deg)
        -- a value from one drive, so not the default (ambiguous).
    """

    nis_limit: float = 3.0
    disagreement_limit: float = 4.0
    pitch_floor: float = math.radians(0.02)
    window: float = 0.5
    min_samples: float = 20.0
    hold: float = 2.0
    tilt_limit: float = math.radians(1.0)
    tilt_window: float = 3.0
    shift_limit: float = math.radians(1.5)
    shift_confirm: float = 1.0
    relevel_std: float = math.radians(0.02)
    relevel_max: float = 6.0
    still_rate: float = 0.05
    spread_share: float = 1.0
    disagreement_nis: float = 0.0
    spread_by_nis: bool = True

    _POSITIVE = ("tilt_limit", "tilt_window", "nis_limit", "disagreement_limit", "pitch_floor",
                 "window", "min_samples")
    _FLAGS = ("spread_by_nis",)


class CheckedEstimator:
    """The model-aided filter with a self-check and the kinematic filter as its fallback.

    Parameters
    ----------
    vehicle, model_config, mount, position, convention : as :class:`ModelEstimator`
        (``mount`` and ``convention`` are the kinematic filter's too).
    kinematic_config : :class:`EstimatorConfig` of the fallback. Unless it sets a
        ``lever_arm`` of its own, the model's ``position`` is its lever arm too: a fallback
        that takes the lever arm's rotation terms for tilt is worse than the model it replaces
        (the independent lever drive, IMU 0.6 m ahead and 0.3 m above: kinematic 0.118 ->
        0.076 / 0.037 -> 0.020 / 0.019 -> 0.011 deg at 10 / 100 / 400 Hz with it).
    check : :class:`CheckConfig`.
    """

    def __init__(self, vehicle=None, model_config: ModelFilterConfig | None = None,
                 kinematic_config: EstimatorConfig | None = None, mount=None, position=None,
                 convention: str = "rep103", check: CheckConfig | None = None):
        self.model = ModelEstimator(vehicle, model_config, mount=mount, position=position,
                                    convention=convention)
        kinematic_config = EstimatorConfig() if kinematic_config is None else kinematic_config
        self._own_lever = any(kinematic_config.lever_arm)
        self.kinematic = PitchEstimator(self._lever_aware(kinematic_config), mount=mount,
                                        convention=convention)
        check = CheckConfig() if check is None else check
        if not isinstance(check, CheckConfig):
            raise ValueError(f"check must be a CheckConfig; got {check!r}")
        self.check = check
        self.reset_check()

    def reset_check(self) -> None:
        """Forget the check's history (the filters' states are kept)."""
        self._dis = 1.0
        # the two filters' squared pitch difference less their variances, over window
        self._d2 = 0.0
        self._tilt = None  # the pitch averaged over tilt_window
        self._g_fast = self._g_slow = None  # levelled gravity direction, 0.3 s and 3 s
        self._shift_since = None
        self._t_shift = None
        self._shift_g: list = []  # IMU-frame gravity directions since the step
        self._refining = False
        #: The last re-levelling's doubt (rad, pitch/roll; NaN before any) and the samples it
        #: averaged.
        self.relevel_std, self.relevel_samples = float("nan"), 0
        self._t = None
        self._fallback = False
        self._quiet_since = None
        self._last = None
        #: Samples checked, samples the model disagreed on, samples given from the fallback,
        #: and how often the output switched to the fallback.
        self.counts = {"checked": 0, "disagree": 0, "fallback": 0, "switches": 0, "tilted": 0,
                       "mount_shifts": 0}

    # -- what the node and the CLI read ------------------------------------------------
    @property
    def stats(self):
        """The model filter's input counters."""
        return self.model.stats

    @property
    def config(self) -> ModelFilterConfig:
        """The model filter's noise model."""
        return self.model.config

    @property
    def consistency(self) -> float:
        """The model filter's windowed NIS over its expectation (1: consistent)."""
        return self.model.consistency

    @property
    def disagreement(self) -> float:
        """The two filters' windowed normalised pitch disagreement (1: consistent)."""
        return self._dis

    @property
    def kinematic_mount_var(self) -> float:
        """What the kinematic filter's pitch variance leaves out (rad^2): a mount levelled
        under a known longitudinal acceleration ``a0`` took the accelerometer's x gain
        error ``k`` times ``a0`` for a tilt, and under the known acceleration ``a`` of now
        the kinematic filter is ``k (a - a0) / g`` of pitch off: after a stop (``a = 0``)
        when levelled under braking, during the braking when levelled at rest. The model
        filter carries ``k`` (``accel_gain_x``); the kinematic one does not, so its pitch
        has this much more doubt (``k`` within ``accel_gain_bound``, its standard deviation
        half of it). Without it, after a 1 m/s^2 stop the kinematic filter's 0.08 deg (a
        0.74 % gain) read as the model being wrong, and the output fell back to the worse
        filter (and, levelled at rest after the stop, during the braking)."""
        m = self.model
        da = m.known_acceleration - m.level_acceleration
        return (da * 0.5 * m.config.accel_gain_bound / m.config.g) ** 2

    @property
    def fallback(self) -> bool:
        """True while the output is the kinematic filter's."""
        return self._fallback

    def set_mount(self, mount, position=None) -> None:
        """Change the mount of both filters (and their lever arm, if given)."""
        self.model.set_mount(mount, position)
        self.kinematic.set_mount(mount)
        if not self._own_lever:
            self.kinematic.set_config(self._lever_aware(self.kinematic.config))

    def _lever_aware(self, config: EstimatorConfig) -> EstimatorConfig:
        """The fallback's config with the model's lever arm, unless it has its own."""
        if self._own_lever:
            return config
        return replace(config, lever_arm=tuple(float(v) for v in self.model.position))

    def set_speed(self, speed: float) -> None:
        """Set the forward speed (m/s) the model filter assumes."""
        self.model.set_speed(speed)

    def set_config(self, config: ModelFilterConfig) -> None:
        """Change the model filter's noise model (the node's run-time parameters)."""
        self.model.set_config(config)

    @property
    def position(self) -> np.ndarray:
        """The IMU's lever arm from the CoG (m), as the model filter has it."""
        return self.model.position

    @property
    def vehicle_accel(self):
        """The model filter's last accelerometer sample in the vehicle frame (m/s^2), or None."""
        return self.model.vehicle_accel

    @property
    def vehicle_gyro(self):
        """The model filter's last gyro sample in the vehicle frame (rad/s), or None."""
        return self.model.vehicle_gyro

    @property
    def last(self):
        """The last estimate given out (None before the first accepted sample)."""
        return self._last

    @property
    def convention(self) -> str:
        """The pitch sign convention of the estimates (setting it sets both filters')."""
        return self.model.convention

    @convention.setter
    def convention(self, value: str) -> None:
        """Set the pitch sign convention of both filters."""
        self.model.convention = self.kinematic.convention = value

    # -- one sample --------------------------------------------------------------------
    def update(self, t, accel, gyro, orientation=None, speed=None,
               longitudinal_acceleration=None) -> ModelEstimate:
        """Fuse one sample in both filters; the model's estimate, or the kinematic one's
        attitude, rates and vertical acceleration when the model disagrees (flagged).

        The roll is always the kinematic filter's (the half car is planar).
        """
        em = self.model.update(t, accel, gyro, speed=speed,
                               longitudinal_acceleration=longitudinal_acceleration)
        ek = self.kinematic.update(t, accel, gyro, orientation, speed,
                                   longitudinal_acceleration)
        if int(em.flags) & _F_REJECTED:
            return em if self._last is None else replace(
                self._last, flags=self._last.flags | Flags.REJECTED)
        if self._mount_moved(float(t), longitudinal_acceleration):
            # Re-levelled: restart both filters on this sample under the new mount.
            self.model.reset()
            self.kinematic.reset()
            em = self.model.update(t, accel, gyro, speed=speed,
                                   longitudinal_acceleration=longitudinal_acceleration)
            ek = self.kinematic.update(t, accel, gyro, orientation, speed,
                                       longitudinal_acceleration)
        flags = self._judge(float(t), em, ek)
        if self._t_shift is not None and float(t) - self._t_shift < 1.0:
            flags |= int(Flags.MOUNT_SHIFT)
        spread = self.check.spread_share * max(self._d2, 0.0)
        if not self._fallback:
            # The excess is the two filters' together; the model's share is what its own
            # innovations say it does not explain (none when they are as expected).
            nis = self.model.consistency
            if self.check.spread_by_nis and math.isfinite(nis):
                spread *= min(1.0, max(0.0, nis - 1.0))
        if self._fallback:
            self._last = replace(em, roll=ek.roll, roll_var=ek.roll_var, pitch=ek.pitch,
                           pitch_var=ek.pitch_var + self.kinematic_mount_var + spread,
                           pitch_rate=ek.pitch_rate,
                           pitch_rate_var=ek.pitch_rate_var,
                           vertical_acceleration=ek.vertical_acceleration,
                           vertical_acceleration_var=ek.vertical_acceleration_var,
                           pitch_acceleration=ek.pitch_acceleration,
                           pitch_acceleration_var=ek.pitch_acceleration_var,
                           flags=Flags(int(em.flags) | flags))
        else:
            self._last = replace(em, roll=ek.roll, roll_var=ek.roll_var,
                                 pitch_var=em.pitch_var + spread,
                                 flags=Flags(int(em.flags) | flags))
        return self._last

    def _mount_moved(self, t: float, la) -> bool:
        """Track the levelled gravity direction; True once a held step says the mount
        moved (then the mount has been levelled again); refine the new mount after it."""
        c = self.check
        f = self.kinematic.vehicle_accel
        if c.shift_limit <= 0 or f is None or self._t is None or t <= self._t:
            return False
        g = np.array(f, dtype=float)
        if la is not None and math.isfinite(la):
            g[0] -= la  # the known longitudinal acceleration is not gravity
        n = float(np.linalg.norm(g))
        if not 0.5 * self.model.config.g < n < 1.5 * self.model.config.g:
            return False
        g /= n
        dt = t - self._t
        if self._refining:
            self._refine(t, g)
        if self._g_fast is None:
            self._g_fast, self._g_slow = g.copy(), g.copy()
            return False
        self._g_fast += min(1.0, dt / 0.3) * (g - self._g_fast)
        step = math.acos(min(1.0, float(self._g_fast @ self._g_slow)
                             / float(np.linalg.norm(self._g_fast) * np.linalg.norm(self._g_slow))))
        if step <= c.shift_limit:
            self._shift_since = None
            if not self._refining:
                self._shift_g = []
            self._g_slow += min(1.0, dt / 3.0) * (g - self._g_slow)
            return False
        if self._shift_since is None:
            self._shift_since = t
            self._shift_g = []
            self._refining = False
        self._keep(t, g)
        if t - self._shift_since < c.shift_confirm:
            return False
        # Levelled with the known acceleration taken out: the gain error's share of it is
        # the model's to find (ModelEstimator.reset ties the x offset's prior to it).
        known = la if la is not None and math.isfinite(la) else 0.0
        self._level_fast(t, dt, known)
        self.counts["mount_shifts"] += 1
        self._t_shift = t
        self._g_fast = self._g_slow = None
        self._shift_since = None
        self._refining = not self.relevel_std <= c.relevel_std
        self._dis, self._d2, self._tilt, self._fallback = 1.0, 0.0, None, False
        return True

    def _keep(self, t: float, g) -> bool:
        """Keep a still sample's gravity direction (IMU frame) for the re-levelling: the
        body not pitching or rolling (the gyro's x, y less the kinematic filter's bias under
        ``still_rate``); a bump's rocking is not gravity. (Not the specific force's size:
        at 10 Hz a phone's aliased wheel hop moves it by 0.2 m/s^2 along z, which leaves
        the direction alone.)"""
        w, last = self.kinematic.vehicle_gyro, self.kinematic.last
        if w is None or last is None:
            return False
        bx, by = last.gyro_bias
        if math.hypot(float(w[0]) - bx, float(w[1]) - by) >= self.check.still_rate:
            return False
        self._shift_g.append((t, self.kinematic.mount_matrix.T @ g))
        return True

    def _refine(self, t: float, g) -> None:
        """One more sample of the new mount's gravity; level again (the states kept) each
        0.5 s, and for the last time once the doubt is ``relevel_std`` or ``relevel_max``
        has passed since the step."""
        c = self.check
        if not self._keep(t, g):
            return
        done = t - self._t_shift + c.shift_confirm >= c.relevel_max
        if not done and t - self._t_level < 0.5:
            return
        self._level(self._shift_g, self.model.level_acceleration)
        if done or self.relevel_std <= c.relevel_std:
            self._refining = False
            self._shift_g = []

    def _level_fast(self, t: float, dt: float, known: float) -> None:
        """Level on the 0.3 s average of the gravity direction (the latest motion counts
        most: the step's first second holds the rocking that may have come with it). Its
        doubt: the sensor's own noise (the kept samples' successive differences) through
        that average (``a / (2 - a)`` of a sample's variance, ``a = dt / 0.3``): 3 samples'
        worth at 10 Hz, 0.1 deg for a phone."""
        G = self._shift_g
        if len(G) > 3:
            V = _rotation(self.model.mount_matrix).apply(np.array([g for _, g in G]))[:, :2]
            white = float(np.sum(np.var(np.diff(V, axis=0), axis=0)) / 2.0)
            a = min(1.0, dt / 0.3)
            sd = math.sqrt(white * a / (2.0 - a))
        else:
            sd = float("inf")
        self._apply_level(self._g_fast, known, sd, len(G), t)

    def _level(self, samples, known: float) -> None:
        """Level again on the mean of ``samples`` ((t, IMU-frame direction) pairs), if its
        doubt -- their scatter over the root of their effective number (AR(1):
        ``n (1 - r) / (1 + r)``, which a rocking body's samples lower) -- is below the
        mount's now."""
        T = np.array([s[0] for s in samples])
        G = np.array([s[1] for s in samples])
        if len(G) < 3:
            return
        R_old = _rotation(self.model.mount_matrix)
        up_v = R_old.apply(G.mean(axis=0))
        up_v /= np.linalg.norm(up_v)
        H = R_old.apply(G)[:, :2] - up_v[:2]
        r = [np.corrcoef(H[1:, k], H[:-1, k])[0, 1] if np.std(H[:, k]) > 0 else 0.0
             for k in range(2)]
        r = min(0.99, max(0.0, float(np.nanmax(r))))
        n_eff = max(1.0, len(G) * (1.0 - r) / (1.0 + r))
        sd = float(np.sqrt(np.sum(np.var(H, axis=0, ddof=1)) / n_eff))
        self._t_level = float(T[-1])
        if sd < self.relevel_std:
            self._apply_level(up_v, known, sd, len(G), float(T[-1]))

    def _apply_level(self, up_v, known: float, sd: float, n: int, t: float) -> None:
        """Level both filters on the vehicle-frame up direction ``up_v`` (yaw kept)."""
        from halfcar.estimation.mount import level_rotation

        R = level_rotation(up_v) * _rotation(self.model.mount_matrix)
        self.model.set_mount(R, level_acceleration=known)
        self.kinematic.set_mount(R)
        self.relevel_std, self.relevel_samples, self._t_level = sd, n, t

    @property
    def mount(self):
        """The mount in use (``R_vehicle_imu``, a scipy Rotation): re-levelled after a shift."""
        return _rotation(self.model.mount_matrix)

    def _judge(self, t: float, em, ek) -> int:
        """Update the windowed disagreement and decide whose output this sample is."""
        c = self.check
        last, self._t = self._t, t
        if last is not None and t > last and not (int(em.flags) & int(Flags.INITIALIZING)):
            d = em.pitch - ek.pitch
            vk = ek.pitch_var + self.kinematic_mount_var
            v = em.pitch_var + vk + c.pitch_floor ** 2
            dt = t - last
            a = min(1.0, dt / max(c.window, c.min_samples * dt))
            self._dis += a * (min(d * d / v, 100.0) - self._dis)
            # What the two covariances do not explain of their squared difference.
            self._d2 += a * (d * d - em.pitch_var - vk - self._d2)
            b = min(1.0, dt / c.tilt_window)
            self._tilt = ek.pitch if self._tilt is None else self._tilt + b * (
                ek.pitch - self._tilt)
        self.counts["checked"] += 1
        nis = self.model.consistency
        bad = nis > c.nis_limit or (self._dis > c.disagreement_limit
                                    and not nis <= c.disagreement_nis)
        flags = 0
        if bad:
            self.counts["disagree"] += 1
            flags = _F_DISAGREE
            if not self._fallback:
                self.counts["switches"] += 1
            self._fallback, self._quiet_since = True, None
        elif self._fallback:
            quiet = nis < 0.5 * c.nis_limit and self._dis < 0.5 * c.disagreement_limit
            if not quiet:
                self._quiet_since = None
            elif self._quiet_since is None:
                self._quiet_since = t
            elif t - self._quiet_since >= c.hold:
                self._fallback = False
        if self._fallback:
            self.counts["fallback"] += 1
            flags |= _F_FALLBACK
        if self._tilt is not None and abs(self._tilt) > c.tilt_limit:
            self.counts["tilted"] += 1
            flags |= _F_TILTED
        return flags

    # -- batch -------------------------------------------------------------------------
    def run(self, imu: ImuSeries, speed=None, longitudinal_acceleration=None):
        """Feed every sample of ``imu``; a :class:`CheckedSeries` (one row per sample)."""
        n = len(imu)
        sp = None if speed is None else np.broadcast_to(np.asarray(speed, float), (n,))
        la = (None if longitudinal_acceleration is None
              else np.broadcast_to(np.asarray(longitudinal_acceleration, float), (n,)))
        quat = imu.orientation
        names = ("pitch", "pitch_var", "pitch_rate", "pitch_rate_var", "roll", "roll_var",
                 "vertical_acceleration", "vertical_acceleration_var")
        cols = {k: np.empty(n) for k in names}
        extra = {k: np.empty(n) for k in ("consistency", "disagreement", "model_pitch",
                                          "kinematic_pitch")}
        flags = np.empty(n, dtype=np.int64)
        for i in range(n):
            e = self.update(imu.t[i], imu.accel[i], imu.gyro[i],
                            None if quat is None else quat[i],
                            None if sp is None else sp[i], None if la is None else la[i])
            for k in names:
                cols[k][i] = getattr(e, k)
            flags[i] = int(e.flags)
            extra["consistency"][i] = self.model.consistency
            extra["disagreement"][i] = self._dis
            mp, kp = self.model.last, self.kinematic.last
            extra["model_pitch"][i] = np.nan if mp is None else mp.pitch
            extra["kinematic_pitch"][i] = np.nan if kp is None else kp.pitch
        return CheckedSeries(t=np.asarray(imu.t, float), flags=flags, **cols, **extra,
                             stats={**self.model.stats.as_dict(), **self.check_summary()})

    def check_summary(self) -> dict:
        """The check's counters and fractions (what ``/diagnostics`` and the CLI report)."""
        n = max(self.counts["checked"], 1)
        return {"check_samples": self.counts["checked"],
                "model_disagrees_samples": self.counts["disagree"],
                "fallback_samples": self.counts["fallback"],
                "fallback_fraction": self.counts["fallback"] / n,
                "fallback_switches": self.counts["switches"],
                "tilted_samples": self.counts["tilted"],
                "mount_shifts": self.counts["mount_shifts"],
                "relevel_std_rad": self.relevel_std, "relevel_samples": self.relevel_samples,
                "static_pitch_rad": float("nan") if self._tilt is None else self._tilt,
                "model_consistency": self.model.consistency,
                "filter_disagreement": self._dis, "fallback_active": self._fallback}


def _rotation(matrix):
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(matrix)


@dataclass
class CheckedSeries:
    """:meth:`CheckedEstimator.run` output (arrays of N): the published estimate, the
    check's statistics, both filters' own pitch, flags and stats."""

    t: np.ndarray
    pitch: np.ndarray
    pitch_var: np.ndarray
    pitch_rate: np.ndarray
    pitch_rate_var: np.ndarray
    roll: np.ndarray
    roll_var: np.ndarray
    vertical_acceleration: np.ndarray
    vertical_acceleration_var: np.ndarray
    consistency: np.ndarray
    disagreement: np.ndarray
    model_pitch: np.ndarray
    kinematic_pitch: np.ndarray
    flags: np.ndarray
    stats: dict

    @property
    def fallback(self) -> np.ndarray:
        """(N,) bool: the row is the kinematic filter's."""
        return (self.flags & int(Flags.FALLBACK)) != 0

    @property
    def accepted(self) -> np.ndarray:
        """(N,) bool: the sample was not rejected."""
        return (self.flags & int(Flags.REJECTED)) == 0
