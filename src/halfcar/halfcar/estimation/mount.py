"""Mount calibration: the rotation from the phone's (IMU's) axes to the vehicle's.

A phone lying tilted in a cup holder reports gravity along some direction ``u``
of its own frame. At standstill (or averaged over level driving) ``u`` is the
vehicle's up axis, which fixes the mount's roll and pitch. The mount's yaw (which
phone axis points forward) is not visible in gravity; it comes from

* ``forward``: a phone axis known to point forward (e.g. ``"x"``, ``"-y"`` or a vector), or
* the direction of the horizontal specific force while the car speeds up or
  brakes, signed by the given longitudinal acceleration (from the speed), or
  else by assuming the phone's x axis points more forward than backward.

The calibration absorbs the road grade and the vehicle's static pitch at the
time of calibration: pitch is then measured relative to that attitude.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from halfcar.estimation.conventions import still_mask
from halfcar.sim.imu import ImuMount, ImuSeries
from halfcar.vehicle.params import GRAVITY

_AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


@dataclass(frozen=True)
class MountCalibration:
    """Result of :func:`calibrate_mount`.

    Attributes
    ----------
    rotation : ``R_vehicle_imu`` (maps IMU-frame vectors into the vehicle frame).
    gravity_imu : unit gravity-up direction found in the IMU frame.
    gravity_magnitude : mean ``|a|`` over the still samples (m/s^2): a scale check.
    n_still : samples used for the gravity direction.
    yaw_source : ``"forward"``, ``"acceleration"`` or ``"assumed"``.
    n_accel : samples used for the forward direction (0 unless ``yaw_source == "acceleration"``).
    tilt_std : standard deviation of the gravity direction found (rad; from the spread of
        the means of up to 10 consecutive blocks of the samples used, so the road's slow
        motion counts, not only the sensor's noise).
    yaw_std : standard deviation of the mount's yaw (rad): 0 for a given ``forward``, from
        the spread of the horizontal specific force for ``"acceleration"``, ``pi`` (unknown)
        for ``"assumed"``.
    longitudinal_removed : True when a given longitudinal acceleration was taken out of
        the specific force (the calibration had to use samples under way).
    level_acceleration : the mean given longitudinal acceleration of the samples levelled on
        (m/s^2; 0 without one): taken out as exactly known, so an accelerometer x gain error
        ``k`` left ``k * level_acceleration`` in the tilt, which
        :class:`~halfcar.estimation.ModelEstimator` reads from this calibration.
    accel_noise, gyro_noise : white noise of one sample (m/s^2, rad/s; RMS over the axes)
        measured on the samples used: the standard deviation of consecutive differences
        over sqrt(2), which slow motion hardly enters (NaN with fewer than 10 pairs, or no
        gyro). What a filter should take as its per-sample noise (see
        :meth:`measured_noise`), rather than a default for the rate.
    """

    rotation: Rotation
    gravity_imu: np.ndarray
    gravity_magnitude: float
    n_still: int
    yaw_source: str
    n_accel: int = 0
    tilt_std: float = float("nan")
    yaw_std: float = float("nan")
    longitudinal_removed: bool = False
    accel_noise: float = float("nan")
    gyro_noise: float = float("nan")
    level_acceleration: float = 0.0

    def measured_noise(self) -> dict:
        """``{"accel_std": ..., "gyro_std": ...}`` of the finite measured noise, for a
        filter config's overrides (``ModelFilterConfig``/``EstimatorConfig``)."""
        out = {"accel_std": self.accel_noise, "gyro_std": self.gyro_noise}
        return {k: float(v) for k, v in out.items() if np.isfinite(v) and v > 0}

    @property
    def rpy(self) -> tuple[float, float, float]:
        """Roll, pitch, yaw of the IMU in the vehicle frame (extrinsic xyz, as ImuMount.rpy)."""
        return tuple(float(a) for a in self.rotation.as_euler("xyz"))

    def describe(self) -> str:
        """One line for a user: the mount's roll/pitch/yaw in degrees with their doubt."""
        r, p, y = np.degrees(self.rpy)
        t, ys = np.degrees(self.tilt_std), np.degrees(self.yaw_std)
        yaw = (f"yaw {y:.1f} deg (assumed: phone x forward; give the forward axis)"
               if self.yaw_source == "assumed" else f"yaw {y:.1f} +- {ys:.1f} deg "
               f"({self.yaw_source})")
        return (f"mount roll {r:.2f}, pitch {p:.2f} +- {t:.2f} deg from gravity over "
                f"{self.n_still} samples; {yaw}")


def _axis(forward) -> np.ndarray:
    if isinstance(forward, str):
        s = forward.strip().lower()
        sign = -1.0 if s.startswith("-") else 1.0
        key = s.lstrip("+-")
        if key not in _AXES:
            raise ValueError(f"forward axis must be one of x, y, z, -x, -y, -z or a vector; "
                             f"got {forward!r}")
        return sign * np.array(_AXES[key])
    v = np.asarray(forward, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) == 0:
        raise ValueError(f"forward axis must be a finite nonzero 3-vector; got {forward!r}")
    return v / np.linalg.norm(v)


def level_rotation(up_imu) -> Rotation:
    """The smallest rotation taking the IMU-frame direction ``up_imu`` onto vehicle +z."""
    u = np.asarray(up_imu, dtype=float)
    u = u / np.linalg.norm(u)
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(u, z)
    s, c = np.linalg.norm(axis), float(u @ z)
    if s < 1e-12:
        return Rotation.identity() if c > 0 else Rotation.from_rotvec([np.pi, 0.0, 0.0])
    return Rotation.from_rotvec(axis / s * np.arctan2(s, c))


def calibrate_mount(imu: ImuSeries, *, still=None, forward=None, longitudinal_acceleration=None,
                    min_longitudinal: float = 0.5, g: float = GRAVITY,
                    body_pitch=None) -> MountCalibration:
    """Estimate ``R_vehicle_imu`` from a drive (REP-103 units: +g up at rest).

    Parameters
    ----------
    imu : the samples (any order; non-finite samples are ignored); ``imu.gyro`` may be None
        (an accelerometer-only phone: the still test is then ``|a|`` alone).
    still : optional boolean mask of samples at rest or in steady level driving;
        by default detected (small rotation, ``|a|`` within 5 % of its median);
        when none is found, all finite samples are averaged.
    forward : optional phone axis pointing forward (``"x"``, ``"-y"``, vector).
    longitudinal_acceleration : optional (N,) dv/dt of the vehicle (m/s^2); signs the
        forward direction found from the horizontal specific force. With it, gravity is
        taken from the samples that are not speeding up or braking (|dv/dt| < 0.05) when
        there are at least 10; otherwise from all still samples with the known
        acceleration taken out along the forward axis (a drive that brakes throughout).
    min_longitudinal : horizontal specific force (m/s^2) above which a sample counts
        as speeding up or braking.
    body_pitch : optional (N,) REP-103 pitch (rad) the body is known to have at each
        sample relative to its attitude at rest (e.g. the steady pitch of braking,
        :meth:`ModelEstimator.steady_pitch`): the mount is then found relative to the body
        at rest, not to its attitude during the calibration.

    Returns
    -------
    MountCalibration
    """
    a = np.asarray(imu.accel, dtype=float)
    # An accelerometer-only phone (REP-145: no gyro): still is |a| alone, no turn test.
    w = np.zeros_like(a) if imu.gyro is None else np.asarray(imu.gyro, dtype=float)
    finite = np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(w), axis=1)
    if not np.any(finite):
        raise ValueError("calibrate_mount: the IMU series has no finite sample")
    la = None
    if longitudinal_acceleration is not None:
        la = np.asarray(longitudinal_acceleration, dtype=float)
        if la.shape != (len(imu),):
            raise ValueError(f"longitudinal_acceleration must have shape ({len(imu)},); "
                             f"got {la.shape}")
        la = np.where(np.isfinite(la), la, 0.0)
    take_out = la is not None  # the known acceleration is taken out of gravity's samples
    if still is None:
        still = still_mask(a, w)
        if la is not None and np.count_nonzero(still & (np.abs(la) < 0.05)) >= 10:
            still = still & (np.abs(la) < 0.05)
            take_out = False  # the car is not speeding up or braking there
        if np.count_nonzero(still) < 3:
            still = finite
    else:
        still = np.asarray(still, dtype=bool)
        if still.shape != (len(imu),):
            raise ValueError(f"still mask must have shape ({len(imu)},); got {still.shape}")
        still = still & finite
        if not np.any(still):
            raise ValueError("calibrate_mount: the still mask selects no finite sample")
    # Trim samples whose direction departs from the robust mean: speeding up at 2 m/s^2
    # changes |a| by only 2 % but tilts it by 11 deg, so the magnitude test alone lets it in.
    sel = np.flatnonzero(still)
    unit = a[sel] / np.linalg.norm(a[sel], axis=1, keepdims=True)
    keep = np.ones(len(sel), dtype=bool)
    for tol in (np.radians(10.0), np.radians(3.0), np.radians(1.5)):
        m = unit[keep].mean(axis=0)
        m /= np.linalg.norm(m)
        ang = np.arccos(np.clip(unit @ m, -1.0, 1.0))
        new = ang < tol
        if np.count_nonzero(new) < 3:
            break
        keep = new
    still = np.zeros(len(imu), dtype=bool)
    still[sel[keep]] = True
    idx = np.flatnonzero(still)
    mean = a[still].mean(axis=0)
    mag = float(np.linalg.norm(a[still], axis=1).mean())
    if not 0.5 * g < mag < 1.5 * g:
        raise ValueError(f"calibrate_mount: |accel| at rest is {mag:.3g} m/s^2, expected about "
                         f"{g:.3f}; convert the data to m/s^2 (REP-103) first")
    up = mean / np.linalg.norm(mean)
    R, source, n_accel, yaw_std = _yaw(a, w, finite, up, forward, la, min_longitudinal,
                                       len(imu))
    removed = take_out and bool(np.any(la[still] != 0))
    if removed:
        # Braking throughout: gravity is the specific force less the known acceleration
        # along the forward axis; the forward axis depends on the levelling, so iterate.
        for _ in range(3):
            fwd_imu = R.inv().apply([1.0, 0.0, 0.0])
            up = (a[still] - la[still, None] * fwd_imu).mean(axis=0)
            up /= np.linalg.norm(up)
            R, source, n_accel, yaw_std = _yaw(a, w, finite, up, forward, la,
                                               min_longitudinal, len(imu))
    if body_pitch is not None:
        bp = np.asarray(body_pitch, dtype=float)
        if bp.shape != (len(imu),) or not np.all(np.isfinite(bp[still])):
            raise ValueError(f"body_pitch must be {len(imu)} finite angles (rad); got shape "
                             f"{bp.shape}")
        # The body was pitched by bp: the vehicle-frame gravity found is Ry(bp) of the
        # body's at rest, so the mount relative to the body at rest is Ry(-bp) after it.
        R = Rotation.from_euler("y", -float(bp[still].mean())) * R
    # The doubt of the gravity direction: the spread of block means (slow motion counts).
    blocks = np.array_split(idx, min(10, len(idx)))
    units = np.array([mean_b / np.linalg.norm(mean_b)
                      for mean_b in (a[b].mean(axis=0) for b in blocks if len(b))])
    ang = np.arccos(np.clip(units @ (mean / np.linalg.norm(mean)), -1.0, 1.0))
    tilt_std = (float(np.sqrt(np.mean(ang ** 2)) / np.sqrt(len(units)))
                if len(units) > 1 else float("nan"))
    return MountCalibration(R, up, mag, int(np.count_nonzero(still)), source, n_accel,
                            tilt_std, yaw_std, removed, _white_noise(a, idx),
                            _white_noise(None if imu.gyro is None else w, idx),
                            0.0 if la is None else float(la[still].mean()))


def _white_noise(x, idx) -> float:
    """Per-sample white noise (RMS over the axes) from consecutive samples among ``idx``."""
    if x is None or len(idx) < 2:
        return float("nan")
    pair = np.flatnonzero(np.diff(idx) == 1)
    if len(pair) < 10:
        return float("nan")
    d = x[idx[pair + 1]] - x[idx[pair]]
    return float(np.sqrt(np.mean(d ** 2) / 2.0))


def _yaw(a, w, finite, up, forward, la, min_longitudinal, n):
    """``R_vehicle_imu`` from the gravity direction ``up`` and the forward axis: the given
    one, or the horizontal specific force's principal direction while speeding up or braking.
    Returns (rotation, source, samples used, yaw std)."""
    R_level = level_rotation(up)
    n_accel = 0
    yaw_std = 0.0
    if forward is not None:
        fwd = R_level.apply(_axis(forward))
        source = "forward"
    else:
        fl = R_level.apply(a[finite])
        horiz = fl[:, :2]
        big = np.linalg.norm(horiz, axis=1) > min_longitudinal
        yaw_quiet = np.abs(w[finite, :] @ up) < 0.05  # not turning: no centripetal force
        sel = big & yaw_quiet
        if np.count_nonzero(sel) >= 3:
            h = horiz[sel]
            # Principal direction of the horizontal specific force = the longitudinal axis.
            _, sv, vt = np.linalg.svd(h, full_matrices=False)
            d = vt[0]
            n_accel = int(np.count_nonzero(sel))
            if la is not None:
                sign = np.sign(np.nansum((h @ d) * la[finite][sel]))
                source = "acceleration"
                # The across-axis spread over the along-axis size, per sample used.
                yaw_std = float(sv[-1] / max(sv[0], 1e-12) / np.sqrt(n_accel))
            else:
                sign = np.sign(d[0]) if d[0] != 0 else 1.0
                source = "assumed"
                yaw_std = float(np.pi)
            fwd = np.array([d[0], d[1], 0.0]) * (sign or 1.0)
        else:
            fwd = R_level.apply([1.0, 0.0, 0.0])
            source = "assumed"
            yaw_std = float(np.pi)
    fwd = np.array([fwd[0], fwd[1], 0.0])
    if np.linalg.norm(fwd) < 1e-6:
        raise ValueError("calibrate_mount: the forward axis is parallel to gravity; "
                         "give another forward axis")
    yaw = np.arctan2(fwd[1], fwd[0])
    return Rotation.from_euler("z", -yaw) * R_level, source, n_accel, yaw_std


def _field(obj, name: str, where: str):
    v = obj.get(name) if isinstance(obj, dict) else getattr(obj, name, None)
    if v is None:
        raise ValueError(f"transform: {where}.{name} is missing")
    return v


def mount_from_transform(transform, *, parent: str | None = "base_link",
                         child: str | None = None):
    """The IMU's :class:`~halfcar.sim.imu.ImuMount` from a ``base_link -> IMU frame`` transform.

    ``transform`` is a ``geometry_msgs/TransformStamped`` (or anything shaped like one:
    ``.transform.translation.{x,y,z}`` and ``.transform.rotation.{x,y,z,w}``, attributes
    or dict keys; a bare ``Transform`` without header works too), as
    ``tf2_ros.Buffer.lookup_transform("base_link", imu_frame, ...)`` returns it. That
    transform maps IMU-frame vectors into ``base_link``: its rotation *is*
    ``R_vehicle_imu`` and its translation the IMU's position in ``base_link`` -- the lever
    arm from the CoG, since the half car's ``base_link`` is its body frame at the CoG.

    ``parent`` / ``child`` (when not None) are checked against the stamped transform's
    ``header.frame_id`` / ``child_frame_id`` (leading ``/`` ignored): a transform of the
    wrong frames is refused rather than silently used. The quaternion is normalised when
    its norm is within 1e-3 of 1 (float32 round-off in the message); otherwise refused.
    """

    tf = transform
    header = tf.get("header") if isinstance(tf, dict) else getattr(tf, "header", None)
    inner = tf.get("transform") if isinstance(tf, dict) else getattr(tf, "transform", None)
    if header is not None:
        for want, name, got in ((parent, "header.frame_id",
                                 _field(header, "frame_id", "header")),
                                (child, "child_frame_id", _field(tf, "child_frame_id",
                                                                 "transform"))):
            if want is not None and str(got).lstrip("/") != str(want).lstrip("/"):
                raise ValueError(f"transform: {name} is {got!r}; expected {want!r} "
                                 f"(look up base_link -> the IMU's frame)")
    inner = tf if inner is None else inner
    tr = _field(inner, "translation", "transform")
    q = _field(inner, "rotation", "transform")
    pos = np.array([float(_field(tr, a, "translation")) for a in "xyz"])
    quat = np.array([float(_field(q, a, "rotation")) for a in "xyzw"])
    if not np.all(np.isfinite(pos)):
        raise ValueError(f"transform: translation must be finite (m); got {pos.tolist()}")
    n = float(np.linalg.norm(quat))
    if not np.all(np.isfinite(quat)) or abs(n - 1.0) > 1e-3:
        raise ValueError(f"transform: rotation must be a unit quaternion (x, y, z, w); got "
                         f"{quat.tolist()} (norm {n:.6g})")
    rot = Rotation.from_quat(quat / n)
    return ImuMount(position=tuple(float(v) for v in pos),
                    rpy=tuple(float(a) for a in rot.as_euler("xyz")))
