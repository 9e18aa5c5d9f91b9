"""Model-aided estimation: a Kalman filter whose process model is the half car.

Where :class:`~halfcar.estimation.PitchEstimator` knows only that the body is a rigid
body (white angular jerk), :class:`ModelEstimator` knows the vehicle: the 4-DOF
half car of :mod:`halfcar.vehicle.model` (Table 3 SUV by default), driven by the unknown
road under each axle. Between two 10 Hz phone samples the body then moves with its
own modes rather than with a polynomial, and the road is estimated on the way.

State (17)::

    [x1, x2, x3, phi, x1', x2', x3', phi',   the half car (paper sign, phi + nose-up)
     u1, v1, u2, v2,                          road height and its rate, front and rear
     b_g, b_x, b_z,                           gyro-y, accel-x and accel-z biases
     dm,                                      the residual mount pitch (rad)
     k_x]                                     the accelerometer's x gain error (accel_gain_x)

The road rate under each axle is a first-order Gauss-Markov process with standard
deviation ``road_slope_std * speed`` and correlation time ``road_correlation_length /
speed``: white slope (what ISO 8608 roads with waviness 2 have) at long wavelengths,
smooth at short ones (a bump). Front and rear roads are independent states: the rear
road is the front road a wheelbase of travel earlier, but holding that delay needs a
delay line of ``wheelbase / (speed dt)`` states (22 at 10 Hz and 4.6 km/h), which
this filter does not carry; the front road's estimate a wheelbase back is fused as a
measurement of the rear road instead (``rear_delay``; keyed by the distance travelled, see
:attr:`ModelEstimator.distance`, see docs/estimator.md). The biases are random walks; the
accelerometer's x bias also absorbs slow longitudinal acceleration.

The linear dynamics are discretised exactly (Van Loan: one matrix exponential gives
the transition and the process-noise covariance for a step ``dt``). Steps are
cached on a 0.1 ms grid and the remainder (< 0.1 ms) is taken with a second-order
series, so jittered phone stamps cost no exponential per sample.

Measurements, in the vehicle frame (the IMU's mount rotation applied first), for an
IMU at lever arm ``r = (rx, ry, rz)`` from the CoG (see :func:`halfcar.sim.imu.specific_force`;
REP-103 pitch is ``-phi``)::

    gyro_y = -phi' + b_g
    f_x    =  (1 + k_x) F_x - dm (F_z - g) + b_x,   F_x = sin(phi) (x3'' + g) - rz phi'' - rx phi'^2
    f_z    =  F_z + dm F_x + b_z,                   F_z = cos(phi) (x3'' + g) + rx phi'' - rz phi'^2

(``dm``: the levelled frame's residual pitch against the body, which gravity at rest cannot
tell from ``b_x``; the body's accelerations, a bump's heave most, separate the two. ``k_x``:
the accelerometer's x scale error, the fit's ``accel_gain_x``; a mount levelled under a known
longitudinal acceleration ``a0`` left ``b_x = -k_x a0`` (see :meth:`ModelEstimator.reset`),
and a change of the known acceleration, a stop most, shows it.)

with ``x3''`` and ``phi''`` the model's accelerations (linear in the state). The
measurement is linearised about the prediction (an EKF step on filterpy's
``KalmanFilter``: the dynamics are linear, only ``sin``/``cos`` and ``phi'^2`` are not).
:meth:`ModelEstimator.run` with ``smooth=True`` adds filterpy's Rauch-Tung-Striebel
backward pass (offline analysis only).

Cost: filterpy's general update runs on the first sample and across gaps; every other step
gets the same equations hand-written (on the cached step, or on a jittered stamp's own
``F, Q``) and, at a regular IMU once the gain has converged, the steady-state gain of the
step's discrete algebraic Riccati equation
(see :meth:`ModelEstimator.update` and :attr:`ModelEstimator.update_paths`).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
from filterpy.kalman import KalmanFilter, rts_smoother

from halfcar.common.blas import _single_threaded_blas
from halfcar.estimation.conventions import CONVENTIONS, to_rep103
from halfcar.estimation.pitch_filter import (
    Estimate,
    EstimatorStats,
    Flags,
    _CheckedConfig,
    _mount_matrix,
)
from halfcar.sim.imu import ImuSeries
from halfcar.sim.sensor_chain import ACCEL_GAIN_BOUND
from halfcar.vehicle.model import state_space
from halfcar.vehicle.params import CG_HEIGHT, GRAVITY, VehicleParams

#: Speed assumed when none is given (m/s): the paper's bump drive (4.57 km/h).
DEFAULT_SPEED = 4.57 / 3.6
N_MODEL = 17
X1, X2, X3, PHI, X1D, X2D, X3D, PHID, U1, V1, U2, V2, BG, BX, BZ, DM, KX = range(N_MODEL)
STATE_NAMES = ("x1", "x2", "x3", "phi", "x1_dot", "x2_dot", "x3_dot", "phi_dot",
               "u1", "u1_dot", "u2", "u2_dot", "gyro_bias_y", "accel_bias_x", "accel_bias_z",
               "mount_pitch_residual", "accel_gain_x")
_DT_GRID = 1e-4  # s: cache step of the exact discretisation
# A step within this of the grid is on it: float seconds of a ROS stamp (sec + 1e-9 nsec,
# ~1.7e9 s since the epoch) resolve 0.24 us, and a microsecond moves no state measurably.
_DT_ON_GRID = 1e-6
_DM_TIME = 600.0  # s: correlation time of the residual mount pitch (a drive's length and more)
_KX_TIME = 600.0  # s: the same for the accelerometer's x gain (constant over a drive)
_REAR = np.array([U2, V2])  # the rear road's rows
_MIDX = np.array([PHI, PHID, BG, BX, BZ, DM, KX])  # what the measurement needs of the state
# Plain-int flags on the per-sample path (IntFlag arithmetic costs ~1 us an operation).
_F_NONE, _F_INIT, _F_GAP = 0, int(Flags.INITIALIZING), int(Flags.GAP)
_F_FEATURE, _F_REAR = int(Flags.ROAD_FEATURE), int(Flags.REAR_ROAD)
#: ModelFilterConfig overrides for a road that is rough throughout (ISO 8608 B and worse).
ROUGH_ROAD = {"roughness_time": 2.0, "road_feature_slope_std": 0.02}


@dataclass(frozen=True)
class ModelFilterConfig(_CheckedConfig):
    """Noise model of :class:`ModelEstimator` (SI units). Defaults suit a phone at 10 Hz.

    Attributes
    ----------
    gyro_std : white noise of one gyro sample (rad/s).
    accel_std : white noise of one accelerometer sample (m/s^2).
    road_slope_std : standard deviation of the road's slope dz/dx (-); the road's
        vertical rate under a wheel has standard deviation ``road_slope_std * speed``.
    road_feature_slope_std : the road's slope standard deviation over a feature (a
        bump, a pothole): used for a step whose innovation's normalised squared size
        exceeds ``gate**2`` (an adaptive process noise: smooth roads keep the tight prior).
    roughness_time : time over which the road's roughness (between smooth and feature level)
        is learned from the innovations (s); 0 (default: smooth roads with features such
        as bumps) keeps only the per-step gate; :data:`ROUGH_ROAD` sets 2 s for rough
        roads (ISO 8608 B and worse; with a feature level of 0.02), where it is better and
        worse on a bump.
    rear_delay : the front road estimated where the front tyre was a wheelbase of travel ago
        is a measurement of the rear road now (its rate rescaled by the speed now over the
        speed then). The distance is the speed given to each update integrated, else the
        last speed (``speed`` at first) carried on by the known longitudinal acceleration
        (it stops at 0: a car braked to a stop stays there), else ``speed`` throughout (the
        delay ``wheelbase / speed``). Under a braking to a stop keyed by the mean speed, the
        rear tyre "met" the bump after the car had stopped short of it.
    rear_road_std : what the road changes between the front and the rear tyre's track
        (m; the height's, and over ``road_correlation_length`` the rate's).
    sensor_delay : the delay of the sensor's internal low-pass (s): its samples are taken as
        the state that long ago. A 2nd-order Butterworth at cutoff ``fc`` delays the band
        below it by ``sqrt(2) / (2 pi fc)`` (40 Hz: 5.6 ms); 0 (default) for none. At
        100-400 Hz the model filter sees the bump's heave acceleration and pitch rate sample
        by sample, and their lag then reads as the wrong motion.
    gate : the innovation gate (Mahalanobis distance, 3 dof) of that switch.
    road_correlation_length : distance over which the road's slope decorrelates (m).
    road_height_length : distance over which the road height under a wheel returns to
        its mean (m): the road's long waves and grade are not separable from an
        accelerometer offset, so the filter holds the road level on average.
    model_force_std : unmodelled body acceleration (white, m/s^2 per sqrt(Hz) as a PSD
        root) on heave and (divided by the half wheelbase) pitch; keeps the filter
        honest when the vehicle is not exactly the model.
    gyro_bias_std0, accel_bias_std0 : prior standard deviation of the gyro-y and accel-z biases.
    accel_bias_x_std0 : prior standard deviation of the accel-x bias: small, because a
        static x offset cannot be told from a pitch (the mount calibration removes it).
    mount_tilt_std0 : prior standard deviation of the residual mount pitch (rad): levelling
        the mount on gravity (at rest) cannot tell an accelerometer bias from a tilt, so the
        levelled frame is off by up to ``accel_bias / g`` about y (0.05 m/s^2: 0.29 deg), and
        the body's heave acceleration leaks into x by that much. The default is a phone's
        accelerometer bias over g; the bump's heave acceleration makes it observable (without
        this state the filter took the leak as pitch and x bias: 0.1-0.14 deg at 400 Hz).
    accel_gain_bound : the accelerometer's x gain error ``k_x`` (state ``accel_gain_x``) is
        within this (-): by default :data:`halfcar.sim.sensor_chain.ACCEL_GAIN_BOUND`, the
        bound of the fit's ``accel_gain`` nuisance too (5 %, a few times a phone's 1 %). Its
        prior standard deviation is half of it;
        0 turns the state off (its prior and its noise are then zero).
        Without it, a braking run-in's ``k_x a_x`` was levelled away as mount tilt and showed
        as a pitch offset of ``k_x a_x / g`` once the car stopped (1 %, 1 m/s^2: 0.06 deg).
    gyro_bias_psd, accel_bias_psd : random-walk PSD of the biases ((unit)^2/s).
    road_std0 : prior standard deviation of the road height (m).
    speed : vehicle speed (m/s) assumed until :meth:`ModelEstimator.update` gets one.
    max_dt : a step longer than this is a gap (counted and flagged; still predicted
        exactly) (s).
    clock_reset : a backward time step larger than this re-anchors the clock (a restarted
        driver, a looped bag): the state is kept, the delayed front road is forgotten (s);
        a smaller one is an out-of-order sample, skipped.
    fast : at a repeated step on the 0.1 ms grid (a regular IMU), run the filter's
        equations hand-written on the cached exact step instead of filterpy's general
        ``predict``/``update`` (same arithmetic, ~1e-12 apart; False: filterpy every step).
    steady_tol : at a regular step, once the filter's gain is within this (relative to
        its largest entry) of the steady-state gain (the step's discrete algebraic Riccati
        equation), use that: ``x = F x + K nu``, the covariance held at its limit, until
        the gate fires or the step changes; 0 never. Off while ``roughness_time`` > 0
        (the road noise then changes every step). The slow states (the biases) reach
        their limit variance sooner this way than the recursion would (minutes).
    cg_height : height of the CoG above the ground (m): braking and driving forces act at
        the ground, so a longitudinal acceleration ``a_x`` is a pitch moment ``m3 a_x h``
        on the body (the load transfer; paper sign, nose-down when braking).
    speed_smoothing : time constant (s) of the filtered derivative of the given speed that
        is the longitudinal acceleration when none is given.
    hold_biases : at a road-feature step (the gate fired) the sensor biases are not
        updated (Schmidt's consider states): the transient of a bump seen at 100-400 Hz is
        not a bias, and without this the accelerometer-x bias took 0.07 m/s^2 of it
        (0.4 deg of pitch, held for seconds after the bump).
    check_window : time over which the filter's consistency (the normalised innovation
        squared, NIS) is averaged (s); see :attr:`ModelEstimator.consistency`.
    g : gravity (m/s^2).
    """

    gyro_std: float = 0.003
    accel_std: float = 0.03
    road_slope_std: float = 0.001
    road_feature_slope_std: float = 0.05
    road_correlation_length: float = 0.1
    road_height_length: float = 3.0
    model_force_std: float = 0.02
    gate: float = 3.0
    rear_delay: bool = True
    roughness_time: float = 0.0
    rear_road_std: float = 0.01
    gyro_bias_std0: float = 0.01
    accel_bias_std0: float = 0.05
    accel_bias_x_std0: float = 0.002
    mount_tilt_std0: float = 0.05 / GRAVITY
    accel_gain_bound: float = ACCEL_GAIN_BOUND
    gyro_bias_psd: float = 1e-9
    accel_bias_psd: float = 1e-6
    road_std0: float = 0.02
    speed: float = DEFAULT_SPEED
    max_dt: float = 0.5
    clock_reset: float = 1.0
    fast: bool = True
    steady_tol: float = 1e-2
    cg_height: float = CG_HEIGHT
    sensor_delay: float = 0.0
    hold_biases: bool = True
    speed_smoothing: float = 0.3
    check_window: float = 2.0
    g: float = GRAVITY

    _POSITIVE = ("gyro_std", "accel_std", "road_slope_std", "road_correlation_length", "speed",
                 "max_dt", "g", "speed_smoothing", "check_window")
    _FLAGS = ("rear_delay", "fast", "hold_biases")


def lowpass_delay(cutoff: float | None, zeta: float = math.sqrt(0.5)) -> float:
    """Group delay (s) at low frequency of a sensor's 2nd-order low-pass at ``cutoff`` Hz
    and damping ``zeta`` (Butterworth by default): ``2 zeta / (2 pi cutoff)``; 0 for None.

    What :attr:`ModelFilterConfig.sensor_delay` should be for a phone whose data sheet (or
    driver) gives its accelerometer's and gyro's bandwidth.
    """
    if cutoff is None:
        return 0.0
    cutoff = float(cutoff)
    if not math.isfinite(cutoff) or cutoff <= 0:
        raise ValueError(f"cutoff must be finite and > 0 Hz; got {cutoff!r}")
    return 2.0 * zeta / (2.0 * math.pi * cutoff)


@dataclass
class ModelEstimate(Estimate):
    """One output of :class:`ModelEstimator`: an :class:`~halfcar.estimation.Estimate` (same
    fields, same REP-103 signs: ``pitch`` positive nose-down, ``roll`` 0 for the planar half
    car, ``vertical_acceleration`` the world-z acceleration at the IMU) plus what the model
    knows: ``heave_acceleration`` at the CoG; ``travel``, the suspension extension
    front/rear about static (m, + extended, as :attr:`halfcar.sim.response.Response.travel`);
    ``road``, the road height under the front and rear tyre relative to where it was at the
    start (m). ``*_var`` are variances.
    """

    heave_acceleration: float = 0.0
    heave_acceleration_var: float = 0.0
    travel: tuple[float, float] = (0.0, 0.0)
    travel_var: tuple[float, float] = (0.0, 0.0)
    road: tuple[float, float] = (0.0, 0.0)
    road_var: tuple[float, float] = (0.0, 0.0)


@dataclass
class ModelEstimateSeries:
    """:meth:`ModelEstimator.run` output: one row per input sample (arrays of N).

    Columns as :class:`ModelEstimate`; ``travel``, ``road`` and their variances are (N, 2);
    ``states`` (N, 17) and ``covariance`` (N, 17, 17) are the filter's (or smoother's)
    full state and covariance, in :data:`STATE_NAMES` order.
    """

    t: np.ndarray
    pitch: np.ndarray
    pitch_rate: np.ndarray
    vertical_acceleration: np.ndarray
    heave_acceleration: np.ndarray
    pitch_acceleration: np.ndarray
    travel: np.ndarray
    road: np.ndarray
    pitch_var: np.ndarray
    pitch_rate_var: np.ndarray
    vertical_acceleration_var: np.ndarray
    heave_acceleration_var: np.ndarray
    pitch_acceleration_var: np.ndarray
    travel_var: np.ndarray
    road_var: np.ndarray
    states: np.ndarray
    covariance: np.ndarray
    flags: np.ndarray
    stats: dict = field(default_factory=dict)

    @property
    def roll(self) -> np.ndarray:
        """Zeros: the model filter estimates no roll (rad)."""
        return np.zeros_like(self.pitch)

    @property
    def accepted(self) -> np.ndarray:
        """(N,) bool: the sample was not rejected."""
        return (self.flags & Flags.REJECTED) == 0

    @property
    def pitch_nose_up(self) -> np.ndarray:
        """The paper's ``phi`` (rad, + nose-up) = ``-pitch``."""
        return -self.pitch

    def acceleration_at(self, x: float) -> tuple[np.ndarray, np.ndarray]:
        """Vertical acceleration of the body point ``x`` m ahead of the CoG and its variance."""
        c = self._rows[0] + x * self._rows[1]
        return self.states @ c, np.einsum("i,nij,j->n", c, self.covariance, c)

    _rows: np.ndarray = field(default=None, repr=False)
    #: (N,) :attr:`ModelEstimator.consistency` after each sample (1: the model explains
    #: the data; NaN while initialising).
    consistency: np.ndarray = None
    #: (N,) this sample's normalised innovation squared (3 dof; NaN where rejected or first).
    innovation_nis: np.ndarray = None


class ModelEstimator:
    """Online model-aided Kalman filter: IMU samples in, :class:`ModelEstimate` out.

    Parameters
    ----------
    vehicle : the half car (single vehicle; Table 3 SUV by default).
    config : noise model.
    mount : ``R_vehicle_imu`` (as :class:`~halfcar.estimation.PitchEstimator` takes it); a
        :class:`~halfcar.estimation.MountCalibration` also gives the longitudinal acceleration
        it levelled under (``level_acceleration``), which ties the x offset's prior to the
        x gain error's (see :meth:`reset`).
    position : the IMU's lever arm from the CoG in the vehicle frame (m); by default
        the ``position`` of an :class:`~halfcar.sim.imu.ImuMount` given as ``mount``, else 0.
    convention : the input's sign convention (see :mod:`halfcar.estimation.conventions`).
    """

    def __init__(self, vehicle: VehicleParams | None = None,
                 config: ModelFilterConfig | None = None, mount=None, position=None,
                 convention: str = "rep103"):
        if convention not in CONVENTIONS:
            raise ValueError(f"convention must be one of {CONVENTIONS}; got {convention!r}")
        vehicle = VehicleParams() if vehicle is None else vehicle
        if vehicle.batch_size is not None:
            raise ValueError("ModelEstimator takes a single vehicle; unbatch it first")
        config = ModelFilterConfig() if config is None else config
        if not isinstance(config, ModelFilterConfig):
            raise ValueError(f"config must be a ModelFilterConfig; got {config!r}")
        self.vehicle, self.config, self.convention = vehicle, config, convention
        self._R_vi = _mount_matrix(mount)
        self._a_level = float(getattr(mount, "level_acceleration", 0.0))
        if position is None:
            position = getattr(mount, "position", (0.0, 0.0, 0.0))
        A, B = state_space(vehicle)
        self._A8, self._B8 = A[0], B[0]
        # Rows giving the body's heave and pitch accelerations from the full state.
        self._acc_rows = np.zeros((2, N_MODEL))
        self._acc_rows[0, :8], self._acc_rows[0, [U1, U2]] = A[0, 6], B[0, 6]
        self._acc_rows[1, :8], self._acc_rows[1, [U1, U2]] = A[0, 7], B[0, 7]
        lf, lr = float(vehicle.lf), float(vehicle.lr)
        self._travel_rows = np.zeros((2, N_MODEL))
        self._travel_rows[0, [X3, PHI, X1]] = 1.0, lf, -1.0
        self._travel_rows[1, [X3, PHI, X2]] = 1.0, -lr, -1.0
        self._set_position(position)
        self._set_longitudinal()
        self.stats = EstimatorStats()
        #: Samples by arithmetic: filterpy's general update, the hand-written one at a
        #: repeated step, the frozen steady-state gain (see :meth:`update`).
        self.update_paths = {"filterpy": 0, "fast": 0, "steady": 0}
        self._speed = float(config.speed)
        self._build_continuous()
        self.reset()

    # -- the model -----------------------------------------------------------------------
    def _set_longitudinal(self) -> None:
        """The body's response to a known longitudinal acceleration ``a_x`` (m/s^2).

        The moment ``m3 a_x h`` adds ``kax a_x`` to ``phi''``; held over a step (ZOH) it moves
        the body states by ``(I - F8) x_eq a_x`` exactly, ``x_eq = -A8^-1 b`` the equilibrium
        it pulls the body to (the body does not drive the road states, so ``F[:8, :8]`` is
        the body's own transition).
        """
        self._kax = float(self.vehicle.m3) * self.config.cg_height / float(self.vehicle.I3)
        b = np.zeros(8)
        b[7] = self._kax
        self._xeq_ax = -np.linalg.solve(self._A8, b)

    def steady_pitch(self, longitudinal_acceleration) -> np.ndarray:
        """The body's steady REP-103 pitch (rad) under a constant longitudinal acceleration
        (m/s^2; array or scalar): the load transfer's, nose-down when braking."""
        return -self._xeq_ax[PHI] * np.asarray(longitudinal_acceleration, dtype=float)

    def _ax_shift(self, F) -> np.ndarray:
        """What the known longitudinal acceleration adds to the body states over a step."""
        return self._ax * (self._xeq_ax - F[:8, :8] @ self._xeq_ax)

    def _build_continuous(self) -> None:
        c, v = self.config, self._speed
        vr = max(v, 0.1)
        tau = c.road_correlation_length / vr
        sig = c.road_slope_std * vr
        A = np.zeros((N_MODEL, N_MODEL))
        A[:8, :8] = self._A8
        A[:8, U1], A[:8, U2] = self._B8[:, 0], self._B8[:, 1]
        A[U1, V1] = A[U2, V2] = 1.0
        A[V1, V1] = A[V2, V2] = -1.0 / tau
        A[U1, U1] = A[U2, U2] = -vr / c.road_height_length
        Qc = np.zeros((N_MODEL, N_MODEL))
        Qc[V1, V1] = Qc[V2, V2] = 2.0 * sig * sig / tau
        # The same road noise at the feature level (a bump): added to the prediction only
        # when the innovation says the road is not smooth (see update).
        sig_f = c.road_feature_slope_std * vr
        Qf = np.zeros((N_MODEL, N_MODEL))
        Qf[V1, V1] = Qf[V2, V2] = 2.0 * max(sig_f * sig_f - sig * sig, 0.0) / tau
        half = 0.5 * float(self.vehicle.wheelbase)
        Qc[X3D, X3D] = c.model_force_std ** 2
        Qc[PHID, PHID] = (c.model_force_std / half) ** 2
        Qc[BG, BG] = c.gyro_bias_psd
        Qc[BZ, BZ] = c.accel_bias_psd
        Qc[BX, BX] = 1e-3 * c.accel_bias_psd  # its drift would be a road grade (see reset)
        # The residual mount pitch: constant over a drive, yet a stable (slowly reverting)
        # mode, so that on a level road, where nothing shows it, the steady-state gain exists.
        A[DM, DM] = -1.0 / _DM_TIME
        Qc[DM, DM] = 2.0 * c.mount_tilt_std0 ** 2 / _DM_TIME
        # The x gain likewise: constant over a drive, shown only where the known a_x changes.
        A[KX, KX] = -1.0 / _KX_TIME
        Qc[KX, KX] = 2.0 * (0.5 * c.accel_gain_bound) ** 2 / _KX_TIME
        self._Ac, self._Qc, self._Qf = A, Qc, Qf
        self._Ac2, self._I_n = A @ A, np.eye(N_MODEL)
        # The sensor's own low-pass delays what it reports by about its group delay: the
        # samples are of the state sensor_delay ago, e^{-A tau} x (the process noise over
        # tau neglected: a few ms).
        tau = c.sensor_delay
        self._back = scipy.linalg.expm(-A * tau) if tau > 0 else None
        # ... and less what a known a_x did over tau (x(t) = F(tau) x(t - tau) + that): at the
        # braked equilibrium e^{-A tau} alone made up a pitch rate of tau m3 h a_x / I3, which
        # the gyro's bias took (0.9 mrad/s at 1 m/s^2, 400 Hz).
        self._back_ax = None
        if tau > 0:
            d = self._xeq_ax - scipy.linalg.expm(self._A8 * tau) @ self._xeq_ax
            self._back_ax = self._back[:, :8] @ d
        self._cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._pow2_table: list[tuple[np.ndarray, np.ndarray]] = []
        self._road_var_stationary = sig * sig
        self._rear_extra = (c.rear_road_std ** 2,
                            (c.rear_road_std * v / c.road_correlation_length) ** 2)
        if hasattr(self, "kf"):
            self._forget_steady()

    def _discrete(self, dt: float, feature: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Transition and process noise of a step ``dt``: exact on the 0.1 ms grid
        (and the feature-level road noise; ``feature=False``: None off the grid, where it costs
        two products a step and is wanted only when the gate fires).

        A new step is composed from the exact steps of ``2^j`` grid units
        (``F(a+b) = F(b) F(a)``, ``Q(a+b) = F(b) Q(a) F(b)^T + Q(b)``), so jittered
        stamps cost a few 17x17 products instead of a matrix exponential each.
        """
        k = round(dt / _DT_GRID)
        if abs(dt - k * _DT_GRID) > _DT_ON_GRID:
            k = int(dt / _DT_GRID + 1e-6)
        hit = self._cache.get(k)
        if hit is None:
            F, Q, Qf = np.eye(N_MODEL), np.zeros((N_MODEL, N_MODEL)), np.zeros((N_MODEL, N_MODEL))
            j = 0
            while k >> j:
                if (k >> j) & 1:
                    Fj, Qj, Qfj = self._pow2(j)
                    F, Q, Qf = Fj @ F, Fj @ Q @ Fj.T + Qj, Fj @ Qf @ Fj.T + Qfj
                j += 1
            hit = (F, 0.5 * (Q + Q.T), 0.5 * (Qf + Qf.T))
            if len(self._cache) < 4096:
                self._cache[k] = hit
        F, Q, Qf = hit
        r = dt - k * _DT_GRID
        if r > _DT_ON_GRID:
            # e^{A r} to second order: relative error ~1e-8 for this vehicle (tested).
            E = self._I_n + r * self._Ac + (0.5 * r * r) * self._Ac2
            F = E @ F
            Q = E @ Q @ E.T + self._Qc * r
            Qf = E @ Qf @ E.T + self._Qf * r if feature else None
        return F, Q, Qf

    def _pow2(self, j: int) -> tuple[np.ndarray, np.ndarray]:
        while len(self._pow2_table) <= j:
            i = len(self._pow2_table)
            if i < 6:  # exact exponentials up to 3.2 ms, then exact doubling
                h = _DT_GRID * 2 ** i
                F, Q = _van_loan(self._Ac, self._Qc, h)
                self._pow2_table.append((F, Q, _van_loan(self._Ac, self._Qf, h)[1]))
            else:
                F, Q, Qf = self._pow2_table[-1]
                self._pow2_table.append((F @ F, F @ Q @ F.T + Q, F @ Qf @ F.T + Qf))
        return self._pow2_table[j]

    def set_config(self, config: ModelFilterConfig) -> None:
        """Change the noise model; the state and covariance are kept."""
        if not isinstance(config, ModelFilterConfig):
            raise ValueError(f"config must be a ModelFilterConfig; got {config!r}")
        old, self.config = self.config, config
        if config.speed != old.speed:
            self.set_speed(config.speed)  # the road model follows the configured speed
        self._set_longitudinal()
        self._build_continuous()
        c = config
        self.kf.R = np.diag([c.gyro_std ** 2, c.accel_std ** 2, c.accel_std ** 2])
        self._R = self.kf.R

    def set_speed(self, speed: float) -> None:
        """Use a new vehicle speed (m/s) for the road model (rebuilds it past a 2 % change)
        and, from now, for the distance travelled that keys the rear road (see
        :attr:`distance`)."""
        self._model_speed(speed)
        if hasattr(self, "kf"):
            self._v_travel = float(speed)

    def _model_speed(self, speed: float) -> None:
        speed = float(speed)
        if not math.isfinite(speed) or speed < 0:
            raise ValueError(f"speed must be finite and >= 0 m/s; got {speed!r}")
        if abs(speed - self._speed) > 0.02 * max(self._speed, 0.1):
            self._speed = speed
            self._build_continuous()

    @property
    def speed(self) -> float:
        """The forward speed (m/s) the model assumes."""
        return self._speed

    # -- state -------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the state (the statistics are kept)."""
        c = self.config
        kf = KalmanFilter(dim_x=N_MODEL, dim_z=3)
        kf.x = np.zeros((N_MODEL, 1))
        sd = np.full(N_MODEL, 1e-3)
        sd[[X1D, X2D, X3D]] = 0.01
        sd[PHID] = 0.01
        sd[[U1, U2]] = 1e-3
        sd[[V1, V2]] = math.sqrt(self._road_var_stationary)
        sd[BG] = c.gyro_bias_std0
        sd[BZ] = c.accel_bias_std0
        # A static x offset is a pitch of the mount (or a road grade): the mount calibration
        # owns it; this small prior only absorbs what the calibration left.
        sd[BX] = c.accel_bias_x_std0
        sd[DM] = c.mount_tilt_std0
        sk = sd[KX] = 0.5 * c.accel_gain_bound
        # Body and wheels sit where the road puts them: their heights share the road's
        # (unknown) level, and differ from it by the small diagonal part.
        P = np.diag(sd ** 2)
        heights = [X1, X2, X3, U1, U2]
        P[np.ix_(heights, heights)] += c.road_std0 ** 2
        # Levelled under a known longitudinal acceleration a0, the mount took the gain's
        # k_x a0 for a tilt: the levelled frame's x offset is -k_x a0 (correlated with k_x).
        a0 = self._a_level
        P[BX, BX] += (a0 * sk) ** 2
        P[BX, KX] = P[KX, BX] = -a0 * sk * sk
        kf.P = P
        kf.R = np.diag([c.gyro_std ** 2, c.accel_std ** 2, c.accel_std ** 2])
        self.kf = kf
        self._t = None
        self._t0 = None
        self._last = None
        self._recorder = None
        self.vehicle_accel = self.vehicle_gyro = None
        self._rough = 0.0  # the road-noise share learned from the innovations (0..1)
        # (distance, u1, v1, var u1, var v1, speed) over the last wheelbase of travel
        self._front: deque = deque()
        self._wheelbase = float(self.vehicle.wheelbase)
        self._s = 0.0  # distance travelled (m; see _advance)
        self._v_travel = self._speed  # the speed it is integrated with (m/s)
        self._F = np.eye(N_MODEL)
        self._Q = np.zeros((N_MODEL, N_MODEL))
        self._R = kf.R
        self._I = np.eye(N_MODEL)
        self._ax = 0.0  # the known longitudinal acceleration (m/s^2) of this step
        self._ax_seen = 0.0  # ... and as the sensor sees it (through its low-pass)
        self._axf = np.zeros(2)  # that low-pass's state (value, rate)
        self._lp_cache: dict = {}  # its exact step per 0.1 ms grid step
        self._v_last = None  # (t, speed) of the last distinct speed sample
        self._nis = 0.0  # this step's normalised innovation squared (3 dof)
        self._nis_avg = 3.0  # its average over check_window (expected: 3)
        self._t_check = None
        self._v_first = None
        self._shift = None  # what the known longitudinal acceleration added this step
        self._forget_steady()

    def _forget_steady(self) -> None:
        """Drop the frozen gain and the gain history (the model or its noise changed)."""
        self._steady = None
        self._steady_on = False
        self._steady_cache: dict = {}  # (step key, rear road fused) -> _Steady or None
        self._n_watch = 0

    @property
    def x(self) -> np.ndarray:
        """The state (17,), in :data:`STATE_NAMES` order (a view of filterpy's ``kf.x``)."""
        return self.kf.x[:, 0]

    @property
    def P(self) -> np.ndarray:
        """The state covariance (17, 17)."""
        return self.kf.P

    @property
    def last(self) -> ModelEstimate | None:
        """The last estimate (None before the first accepted sample)."""
        return self._last

    @property
    def initialized(self) -> bool:
        """True once the filter has taken its first sample."""
        return self._t is not None

    @property
    def level_acceleration(self) -> float:
        """The known longitudinal acceleration (m/s^2) the mount was levelled under."""
        return self._a_level

    @property
    def known_acceleration(self) -> float:
        """The known longitudinal acceleration (m/s^2) of the last step (given, or the
        speed's filtered derivative; 0 without either)."""
        return self._ax

    @property
    def mount_matrix(self) -> np.ndarray:
        """A copy of the rotation from the IMU frame to the vehicle frame (3 x 3)."""
        return self._R_vi.copy()

    def set_mount(self, mount, position=None, level_acceleration=None) -> None:
        """Change ``R_vehicle_imu`` and, if given (or ``mount`` is an
        :class:`~halfcar.sim.imu.ImuMount`), the lever arm; the state is kept.

        ``level_acceleration`` (m/s^2; or a :class:`~halfcar.estimation.MountCalibration`'s):
        the known longitudinal acceleration the new mount was levelled under, used from the
        next :meth:`reset`.
        """
        R = _mount_matrix(mount)
        if level_acceleration is None:
            level_acceleration = getattr(mount, "level_acceleration", None)
        if level_acceleration is not None:
            self._a_level = float(level_acceleration)
        if position is None:
            position = getattr(mount, "position", None)
        if position is not None:
            self._set_position(position)
            if hasattr(self, "kf"):
                self._forget_steady()  # H changed
        self._R_vi = R

    def _set_position(self, position) -> None:
        """The IMU's lever arm from the CoG: the measurement rows that depend on it."""
        r = np.asarray(position, dtype=float)
        if r.shape != (3,) or not np.all(np.isfinite(r)):
            raise ValueError(f"position must be 3 finite numbers (m); got {position!r}")
        self._r = r
        rx, rz = r[0], r[2]
        Hc = np.zeros((3, N_MODEL))  # the state-independent part of H
        Hc[0, PHID], Hc[0, BG] = -1.0, 1.0
        Hc[1] = -rz * self._acc_rows[1]  # the bias columns are added in _measure
        Hc[2] = rx * self._acc_rows[1]
        self._H_const = Hc
        self._rows_out = self._make_output_rows()

    @property
    def position(self) -> np.ndarray:
        """The IMU's lever arm from the CoG (m, vehicle frame)."""
        return self._r.copy()

    # -- one sample --------------------------------------------------------------------
    def _h(self, x: np.ndarray) -> np.ndarray:
        """Predicted measurement ``h(x)`` (3,)."""
        if self._back is not None:
            x = self._back @ x - self._ax * self._back_ax
        g = self.config.g
        rx, rz = self._r[0], self._r[2]
        ah, ap = (self._acc_rows @ x).tolist()
        ax = self._ax_seen
        ap += self._kax * ax
        phi, w, bg, bx, bz, dm, kx = x[_MIDX].tolist()
        sp, cp = math.sin(phi), math.cos(phi)
        fx = sp * (ah + g) + cp * ax - rz * ap - rx * w * w
        fz = cp * (ah + g) - sp * ax + rx * ap - rz * w * w - g
        return np.array([-w + bg, (1.0 + kx) * fx - dm * fz + bx, fz + dm * fx + bz])

    def _measure(self, x: np.ndarray):
        """Predicted measurement ``h(x)`` and its Jacobian ``H`` (3, 17)."""
        back = self._back
        if back is not None:
            x = back @ x - self._ax * self._back_ax
        g = self.config.g
        rx, rz = self._r[0], self._r[2]
        a0, Hc = self._acc_rows[0], self._H_const
        ah, ap = (self._acc_rows @ x).tolist()
        ax = self._ax_seen
        ap += self._kax * ax
        phi, w, bg, bx, bz, dm, kx = x[_MIDX].tolist()
        sp, cp = math.sin(phi), math.cos(phi)
        # The body's specific force at the IMU (x, and z less g), then the residual mount
        # pitch dm turning it into the levelled frame (see ModelFilterConfig.mount_tilt_std0).
        fx = sp * (ah + g) + cp * ax - rz * ap - rx * w * w
        fz = cp * (ah + g) - sp * ax + rx * ap - rz * w * w - g
        h = np.array([-w + bg, (1.0 + kx) * fx - dm * fz + bx, fz + dm * fx + bz])
        Dx = Hc[1] + sp * a0
        Dz = Hc[2] + cp * a0
        Dx[PHI] += cp * (ah + g) - sp * ax
        Dz[PHI] -= sp * (ah + g) + cp * ax
        Dx[PHID] -= 2.0 * rx * w
        Dz[PHID] -= 2.0 * rz * w
        H = np.empty((3, N_MODEL))
        H[0] = Hc[0]
        H[1] = (1.0 + kx) * Dx - dm * Dz
        H[2] = Dz + dm * Dx
        H[1, BX] += 1.0
        H[2, BZ] += 1.0
        H[1, DM] = -fz
        H[2, DM] = fx
        H[1, KX] = fx
        if back is not None:
            H = H @ back
        return h, H

    def update(self, t, accel, gyro, orientation=None, speed=None,
               longitudinal_acceleration=None) -> ModelEstimate:
        """Fuse one sample and return the current estimate.

        ``accel`` (specific force) and ``gyro`` are (3,) in the IMU frame; ``speed``
        (m/s, optional) updates the road model, and its filtered derivative (time constant
        ``speed_smoothing``) is the vehicle's longitudinal acceleration unless
        ``longitudinal_acceleration`` (m/s^2) is given: the model then carries the pitch of
        braking and accelerating (the moment ``m3 a_x cg_height``) and the accelerometer's
        ``a_x``. Without either, the speed is taken as constant. ``orientation`` is accepted for
        interface parity with :class:`~halfcar.estimation.PitchEstimator` and not used:
        a phone's fused orientation carries its own filter's lag. A rejected sample
        (non-finite, duplicate or out of order) returns the previous estimate with
        ``Flags.REJECTED``; the state is untouched.

        Which arithmetic runs (counted in :attr:`update_paths`): filterpy's
        ``predict``/``update`` on the first sample and across a gap; at any other step the
        same equations hand-written (``"fast"``) on the cached exact ``F, Q`` (a step on the
        0.1 ms grid: a regular IMU, also across dropped samples) or on the step's own
        (a jittered stamp: the grid's steps and a series for the remainder); and, once the
        gain is within ``steady_tol`` of its steady state, the
        steady-state gain: a few matrix-vector products per sample (``"steady"``), left
        for the full update as soon as the innovation gate fires, the step changes or the
        rear-road measurement comes or goes.
        """
        st = self.stats
        st.samples += 1
        t = float(t)
        accel = np.asarray(accel, dtype=float)
        gyro = np.asarray(gyro, dtype=float)
        if accel.shape != (3,) or gyro.shape != (3,):
            raise ValueError(f"accel and gyro must have 3 components; got shapes "
                             f"{accel.shape} and {gyro.shape}")
        # One sum tells a finite sample (the common case); the exact test only when it is not.
        if not math.isfinite(t + float(accel.sum()) + float(gyro.sum())) and not (
                math.isfinite(t) and np.isfinite(accel).all() and np.isfinite(gyro).all()):
            st.nonfinite += 1
            return self._rejected(t)
        if self.convention != "rep103":
            accel, gyro = to_rep103(accel, gyro, self.convention, self.config.g)
        if speed is not None and math.isfinite(speed):
            self._model_speed(abs(speed))
        self._longitudinal(t, speed, longitudinal_acceleration)
        f = self._R_vi @ accel
        w = self._R_vi @ gyro
        fl, wl = f.tolist(), w.tolist()
        z = np.array([wl[1], fl[0], fl[2] - self.config.g])
        self.vehicle_accel, self.vehicle_gyro = f, w
        if self._t is None:
            if speed is not None and math.isfinite(speed):
                self._v_travel = abs(float(speed))
            return self._full_step(t, None, z, w, _F_NONE)
        dt = t - self._t
        if dt == 0.0:
            st.duplicate += 1
            return self._rejected(t)
        if dt < 0.0:
            if -dt <= self.config.clock_reset:
                st.out_of_order += 1
                return self._rejected(t)
            # the clock jumped back: re-anchor on this sample, forget the front road's history
            st.clock_resets += 1
            self._front.clear()
            return self._full_step(t, None, z, w, int(Flags.CLOCK_RESET))
        if dt > st.max_dt:
            st.max_dt = dt
        self._advance(dt, speed)
        if not (self.config.fast and dt <= self.config.max_dt):
            return self._full_step(t, dt, z, w, _F_NONE)
        k = round(dt / _DT_GRID)
        if abs(dt - k * _DT_GRID) > _DT_ON_GRID:
            # A jittered stamp: the same hand-written step on this step's F, Q (no steady gain)
            return self._fast_step(t, dt, None, z, w)
        s = self._steady
        if s is not None and self._steady_on and s.key == k:
            est = self._steady_step(t, s, z, w)
            if est is not None:
                return est
        return self._fast_step(t, dt, k, z, w)

    def _longitudinal(self, t: float, speed, given) -> None:
        """This step's longitudinal acceleration: given, or the filtered derivative of the
        speed between its distinct samples (a GPS at 1 Hz repeats its value in between)."""
        ax = self._ax
        if given is not None and math.isfinite(given):
            ax = float(given)
        elif speed is not None and math.isfinite(speed):
            v = abs(float(speed))
            last = self._v_last
            if last is None or t < last[0]:
                self._v_last = (t, v)
            elif v == 0.0 and last[1] == 0.0:
                ax = 0.0  # standing still
                self._v_last = (t, v)
            elif t > last[0] and (v != last[1] or t - last[0] > 1.0):
                dt = t - last[0]
                raw = (v - last[1]) / dt
                first = last[0] == self._v_first
                a = 1.0 if first else dt / (dt + self.config.speed_smoothing)
                ax = ax + a * (raw - ax)
                self._v_last = (t, v)
            if last is None:
                self._v_first = t
        if ax != self._ax and self._t0 is not None and self._t - self._t0 < 1.0:
            # Still initialising: the body sits at the equilibrium of the acceleration it
            # was under when the filter started (a drive that starts braking).
            self.kf.x[:8, 0] += self._xeq_ax * (ax - self._ax)
            self._steady_on = False
        self._ax = ax
        self._ax_seen = self._seen(t, ax)

    def _seen(self, t: float, ax: float) -> float:
        """The known longitudinal acceleration as the sensor reports it at ``t``: through the
        sensor's low-pass, a 2nd-order Butterworth of group delay ``sensor_delay`` (cutoff
        ``sqrt(2) / (2 pi sensor_delay)``, as :func:`lowpass_delay`), exact for ``ax`` held
        over the step. The low-pass delays the input as it delays the state: without it a
        stop's step in a_x, seen early by a sample at 100-400 Hz, read as an x gain error of
        the wrong sign."""
        tau = self.config.sensor_delay
        last = self._t
        y = self._axf
        if tau <= 0 or last is None:
            y[0], y[1] = ax, 0.0
            return ax
        dt = t - last
        if dt <= 0:
            return float(y[0])
        if ax == y[0] and y[1] == 0.0:
            return ax  # settled
        k = round(dt / _DT_GRID)
        E = self._lp_cache.get(k)
        if E is None:
            wn = math.sqrt(2.0) / tau  # zeta = sqrt(1/2): 2 zeta / wn = tau
            M = np.zeros((3, 3))
            M[0, 1] = 1.0
            M[1] = [-wn * wn, -math.sqrt(2.0) * wn, wn * wn]
            E = scipy.linalg.expm(M * (k * _DT_GRID if k else dt))[:2]
            if len(self._lp_cache) < 256:
                self._lp_cache[k] = E
        y0, y1 = float(y[0]), float(y[1])
        y[0] = E[0, 0] * y0 + E[0, 1] * y1 + E[0, 2] * ax
        y[1] = E[1, 0] * y0 + E[1, 1] * y1 + E[1, 2] * ax
        if abs(y[0] - ax) < 1e-9 and abs(y[1]) < 1e-9:
            y[0], y[1] = ax, 0.0
        return float(y[0])

    def _at_model_speed(self) -> bool:
        """The travel speed is the road model's (within set_speed's 2 %)."""
        return abs(self._v_travel - self._speed) <= 0.02 * max(self._speed, 0.1)

    def _check(self, t: float) -> None:
        """Average this step's NIS over ``check_window`` (capped at 4x the gate's square:
        one bump is a few samples, a wrong model is every sample)."""
        last = self._t_check
        self._t_check = t
        if last is None:
            return
        a = min(1.0, (t - last) / self.config.check_window)
        self._nis_avg += a * (min(self._nis, 4.0 * self.config.gate ** 2) - self._nis_avg)

    @property
    def consistency(self) -> float:
        """The NIS averaged over ``check_window``, divided by its expectation (3 dof):
        about 1 when the model explains the data, well above 1 when it does not (an
        unknown car, a wrong mount, a manoeuvre it was not told of)."""
        return self._nis_avg / 3.0

    # -- the three arithmetics of one step -----------------------------------------------
    def _full_step(self, t, dt, z, w, flags: int) -> ModelEstimate:
        """filterpy's predict and update (first sample, a changed step, a gap)."""
        kf, st = self.kf, self.stats
        self.update_paths["filterpy"] += 1
        self._steady_on = False
        if dt is None:
            if self._t0 is None and self._ax:
                kf.x[:8, 0] = self._xeq_ax * self._ax  # start at the body's equilibrium
            self._t0 = t
            self._F = np.eye(N_MODEL)
            self._Q = np.zeros((N_MODEL, N_MODEL))
        else:
            if dt > self.config.max_dt:
                st.gaps += 1
                flags |= _F_GAP
            self._F, self._Q, Qf = self._discrete(dt)
            kf.predict(F=self._F, Q=self._Q)
            if self._ax:
                self._shift = self._ax_shift(self._F)
                kf.x[:8, 0] += self._shift
            if self.config.rear_delay:
                x, P, flags = self._rear_road(t, kf.x[:, 0], kf.P, flags)
                kf.x, kf.P = x[:, None], P
        x = kf.x[:, 0]
        h, H = self._measure(x)
        if dt is not None:
            nu = z - h
            S = H @ kf.P @ H.T + kf.R
            Si = np.linalg.inv(S)
            nis = float(nu @ Si @ nu)
            lam, flags = self._road_noise(nis, H, Si, Qf, dt, flags)
            if lam > 0:
                kf.P = kf.P + lam * Qf
                self._Q = self._Q + lam * Qf
                nis = float(nu @ np.linalg.solve(H @ kf.P @ H.T + kf.R, nu))
            self._nis = nis
        self._t = t
        st.accepted += 1
        if flags & _F_FEATURE and self.config.hold_biases:
            PHt = kf.P @ H.T
            S = H @ PHt + kf.R
            xs, Ps = _consider_biases(x, kf.P, PHt, PHt @ np.linalg.inv(S), z - h, S)
            kf.x, kf.P = xs[:, None], 0.5 * (Ps + Ps.T)
            return self._commit(t, kf.x[:, 0], kf.P, self._F, self._Q, w, flags)
        # EKF step on filterpy's linear update: z - h(x) = (z - h(x) + H x) - H x.
        kf.update((z - h + H @ x)[:, None], H=H)
        return self._commit(t, kf.x[:, 0], kf.P, self._F, self._Q, w, flags)

    def _fast_step(self, t, dt, k, z, w) -> ModelEstimate:
        """The same equations as :meth:`_full_step`, hand-written on the cached exact step
        (``k``: its grid key, None for a step off the grid, which never freezes the gain)."""
        kf, st, c = self.kf, self.stats, self.config
        self.update_paths["fast"] += 1
        self._steady_on = False  # back to it once the gain is (see _steady_watch)
        F, Q, Qf = self._discrete(dt, c.roughness_time > 0)
        flags = _F_NONE
        x = F @ kf.x[:, 0]
        if self._ax:
            self._shift = self._ax_shift(F)
            x[:8] += self._shift
        P = F @ kf.P @ F.T + Q
        if c.rear_delay:
            x, P, flags = self._rear_road(t, x, P, flags)
        h, H = self._measure(x)
        nu = z - h
        PHt = P @ H.T
        Si = _inv3(H @ PHt + self._R)
        nis = float(nu @ Si @ nu)
        lam, flags = self._road_noise(nis, H, Si, Qf, dt, flags)
        Qe = Q
        if lam > 0:
            if Qf is None:
                Qf = self._discrete(dt)[2]
            P = P + lam * Qf
            Qe = Q + lam * Qf
            PHt = P @ H.T
            Si = _inv3(H @ PHt + self._R)
            nis = float(nu @ Si @ nu)
        self._nis = nis
        K = PHt @ Si
        if flags & _F_FEATURE and c.hold_biases:
            x, P = _consider_biases(x, P, PHt, K, nu, H @ PHt + self._R)
        else:
            x = x + K @ nu
            # Joseph form, as filterpy: P - K S K' loses this ill-conditioned covariance
            # (heights of 0.02 m beside biases of 1e-5) to round-off within 50 steps.
            P = P - K @ PHt.T
        P = 0.5 * (P + P.T)
        self._t = t
        st.accepted += 1
        if (k is not None and lam == 0 and c.steady_tol > 0 and c.roughness_time == 0
                and self._at_model_speed()):
            self._steady_watch(k, F, Q, H, K, bool(flags & _F_REAR))
        return self._commit(t, x, P, F, Qe, w, flags)

    def _steady_step(self, t, s, z, w) -> ModelEstimate | None:
        """The frozen steady-state gain: ``x = F x``, the rear road, ``x += K nu``.

        None (nothing changed) when the step needs the full update instead: the rear road
        is not measurable now, or the innovation exceeds the gate (a road feature).
        """
        x = s.F @ self.kf.x[:, 0]
        if self._ax:
            self._shift = self._ax_shift(s.F)
            x[:8] += self._shift
        flags = _F_NONE
        if self.config.rear_delay:
            zr = self._rear_measurement(t)
            if (zr is None) != (s.Kr is None):
                return None  # the rear road came or went: another steady state
            if zr is not None and (zr[2] != 1.0 or not self._at_model_speed()):
                return None  # a speed change: the frozen rear-road gain is not this step's
            if zr is not None:
                x = x + s.Kr @ (zr[0] - x[_REAR])
                flags = _F_REAR
        nu = z - self._h(x)
        nis = float(nu @ s.Si @ nu)
        if nis > self.config.gate ** 2:
            return None
        self._nis = nis
        x = x + s.Ki @ nu
        self.update_paths["steady"] += 1
        self._t = t
        self.stats.accepted += 1
        return self._commit(t, x, s.P, s.F, s.Q, w, flags, s.var)

    def _commit(self, t, x, P, F, Q, w, flags: int, var=None) -> ModelEstimate:
        """Store the posterior, feed the smoother's record and the rear-road history."""
        kf = self.kf
        kf.x, kf.P = x[:, None], P
        if self._recorder is not None:
            self._recorder.append((F, Q, x.copy(), P.copy(), self._shift))
        self._shift = None
        y = (self._rows_out @ x).tolist()
        v = self._output_var(P) if var is None else var
        if self.config.rear_delay:
            buf, rec = self._front, (self._s, y[5], y[10], v[5], v[10], self._v_travel)
            if buf and self._s <= buf[-1][0] + 1e-9:
                buf[-1] = rec  # standing still: the latest estimate of the same spot
            else:
                buf.append(rec)
        if t - self._t0 < 1.0:
            flags |= _F_INIT
        else:
            self._check(t)
        est = self._estimate(t, y, v, w, Flags(flags))
        self._last = est
        return est

    def _steady_watch(self, k, F, Q, H, K, rear: bool) -> None:
        """Switch to the steady-state gain once this step's gain is within ``steady_tol``
        of it (relative to its largest entry; checked every 8th regular step): after the
        start-up transient, and again after each road feature."""
        self._n_watch += 1
        if self._n_watch & 7:
            return
        key = (k, rear)
        if key not in self._steady_cache:
            if len(self._steady_cache) >= 8:
                self._steady_cache.clear()
            self._steady_cache[key] = self._steady_state(k, F, Q, H, rear)
        s = self._steady_cache[key]
        if s is not None and float(np.max(np.abs(K - s.Ki))) <= self.config.steady_tol * s.scale:
            self._steady, self._steady_on = s, True

    def _steady_state(self, k, F, Q, H, rear: bool):
        """The filter's limit for this step: the discrete algebraic Riccati equation of the
        step (rear road and IMU stacked, their noises independent, so the same as the two
        sequential updates), linearised where the filter is now.

        The slow states (the accelerometer-x bias, whose variance falls over ~10^3 s)
        would take the recursion itself far longer to get there than the fast ones.
        The rear road's noise depends on the front road's posterior variance: a fixed
        point, reached in a few solves. None if the equation has no stabilising solution.
        """
        R = self._R
        r0, r1 = self._rear_extra
        P = self.kf.P
        pu, pv = P[U1, U1], P[V1, V1]
        Hr = np.zeros((2, N_MODEL))
        Hr[0, U2] = Hr[1, V2] = 1.0
        try:
            for _ in range(20 if rear else 1):
                if rear:
                    Rr = np.diag([2.0 * pu + r0, 2.0 * pv + r1])
                    Ha = np.vstack([Hr, H])
                    Ra = scipy.linalg.block_diag(Rr, R)
                else:
                    Ha, Ra = H, R
                with _single_threaded_blas():
                    X = scipy.linalg.solve_discrete_are(F.T, Ha.T, Q, Ra)
                X = 0.5 * (X + X.T)
                if rear:
                    Kr = X[:, _REAR] @ np.linalg.inv(X[np.ix_(_REAR, _REAR)] + Rr)
                    Pr = X - Kr @ X[_REAR, :]
                else:
                    Kr, Pr = None, X
                PHt = Pr @ H.T
                Si = np.linalg.inv(H @ PHt + R)
                Ki = PHt @ Si
                Pp = Pr - Ki @ PHt.T
                Pp = 0.5 * (Pp + Pp.T)
                if not rear or (abs(Pp[U1, U1] - pu) <= 1e-9 * pu
                                and abs(Pp[V1, V1] - pv) <= 1e-9 * pv):
                    break
                pu, pv = Pp[U1, U1], Pp[V1, V1]
        except (np.linalg.LinAlgError, ValueError):
            return None
        if not np.all(np.isfinite(Pp)):
            return None
        return _Steady(k, F, Q, Kr, Ki, Si, Pp, self._output_var(Pp))

    # -- shared pieces of a step ---------------------------------------------------------
    def _road_noise(self, nis: float, H, Si, Qf, dt: float, flags: int) -> tuple[float, int]:
        """The share of the feature-level road noise for this step (0: the smooth prior)."""
        lam = 0.0
        c = self.config
        if c.roughness_time > 0:
            # Covariance matching: the share of the feature-level road noise that makes
            # the innovation's size what the filter expects (3 dof), averaged over
            # roughness_time -- a rough road keeps it up, a smooth one lets it decay.
            M = H @ Qf @ H.T
            tr = float(np.sum(Si * M))
            step = max(0.0, (nis - 3.0) / tr) if tr > 0 else 0.0
            a = min(1.0, dt / c.roughness_time)
            self._rough += a * (min(step, 1.0) - self._rough)
            lam = self._rough
        if nis > c.gate ** 2:
            # The road is not smooth over this step: the feature-level road noise.
            lam = 1.0
            flags |= _F_FEATURE
            self.stats.road_features += 1
        return lam, flags

    def _advance(self, dt: float, speed) -> None:
        """Distance travelled over a step (trapezoid): the speed given, else the last one
        carried on by the known longitudinal acceleration (a stop stays stopped), else the
        model's constant speed."""
        v0 = self._v_travel
        if speed is not None and math.isfinite(speed):
            v1 = abs(float(speed))
        else:
            v1 = max(0.0, v0 + self._ax * dt)
        self._s += 0.5 * (v0 + v1) * dt
        self._v_travel = v1

    @property
    def distance(self) -> float:
        """Distance travelled since the first sample (m): what keys the rear road to the
        front (see :meth:`_advance`: the speed given, else integrated known acceleration)."""
        return self._s

    @property
    def travel_speed(self) -> float:
        """The forward speed (m/s) the distance is integrated with, this sample."""
        return self._v_travel

    def _rear_measurement(self, t: float):
        """(z, r, ratio): the front road where the front tyre was a wheelbase of travel ago,
        as a measurement of the rear road now, and its variances; None when the front has
        not been there yet. The road's rate is its slope times the speed, so the front's
        rate then is rescaled by ``ratio`` = the speed now over the speed then (a stop: 0).
        """
        sd = self._s - self._wheelbase
        buf = self._front
        while len(buf) > 1 and buf[1][0] <= sd:
            buf.popleft()
        if len(buf) < 2 or buf[0][0] > sd:
            return None  # the front has not been there yet (start, or after a gap)
        (s0, u0, v0, pu0, pv0, w0), (s1, u1, v1, pu1, pv1, w1) = buf[0], buf[1]
        a = (sd - s0) / (s1 - s0)
        if a > 1.0 + 1e-9:
            return None  # a gap in the front history
        vn = self._v_travel
        vt = w0 + a * (w1 - w0)
        q = vn / max(vt, 0.1) if abs(vn - vt) > 1e-9 * max(vt, 1.0) else 1.0
        z = np.array([u0 + a * (u1 - u0), q * (v0 + a * (v1 - v0))])
        # The estimate then is correlated with the state now: its variance counts twice.
        r0 = self._rear_extra[0]
        r1 = (self.config.rear_road_std * vn / self.config.road_correlation_length) ** 2
        return z, (2.0 * (pu0 + a * (pu1 - pu0)) + r0,
                   2.0 * q * q * (pv0 + a * (pv1 - pv0)) + r1), q

    def _rear_road(self, t: float, x, P, flags: int):
        """The rear tyre rolls over the road the front tyre crossed a wheelbase of travel ago:
        fuse that as a measurement of the rear road (a 2-D update, closed-form inverse)."""
        m = self._rear_measurement(t)
        if m is None:
            return x, P, flags
        z, (r0, r1), _ = m
        PHt = P[:, _REAR]
        s00, s01, s11 = P[U2, U2] + r0, P[U2, V2], P[V2, V2] + r1
        det = s00 * s11 - s01 * s01
        Si = np.array([[s11, -s01], [-s01, s00]]) / det
        K = PHt @ Si
        return x + K @ (z - x[_REAR]), P - K @ PHt.T, flags | _F_REAR

    def _rejected(self, t) -> ModelEstimate:
        if self._last is None:
            nan = float("nan")
            return ModelEstimate(t, nan, nan, nan, nan, nan, nan, nan, nan,
                                 flags=Flags.REJECTED | Flags.INITIALIZING)
        e = self._last
        return ModelEstimate(**{**e.__dict__, "flags": e.flags | Flags.REJECTED})

    def _output_rows(self) -> np.ndarray:
        return self._rows_out

    def _make_output_rows(self) -> np.ndarray:
        """(11, 17): heave acc, pitch acc, acc at the IMU point, travel f/r, road f/r, then
        phi, phi', the gyro bias and u1' (one product gives every output of a step)."""
        rx = self._r[0]
        rows = np.zeros((11, N_MODEL))
        rows[:2] = self._acc_rows
        rows[2] = self._acc_rows[0] + rx * self._acc_rows[1]
        rows[3:5] = self._travel_rows
        rows[5, U1] = rows[6, U2] = 1.0
        rows[7, PHI] = rows[8, PHID] = rows[9, BG] = rows[10, V1] = 1.0
        return rows

    def _output_var(self, P) -> list:
        """Variances of the output rows (:meth:`_make_output_rows`)."""
        rows = self._rows_out
        return ((rows @ P) * rows).sum(axis=1).tolist()

    def _estimate(self, t, y, v, w, flags) -> ModelEstimate:
        """The estimate from the output rows' values ``y`` and variances ``v``."""
        wl = w.tolist()
        return ModelEstimate(
            t=t, roll=0.0, pitch=-y[7], pitch_rate=-y[8],
            vertical_acceleration=y[2], roll_var=0.0, pitch_var=v[7],
            pitch_rate_var=v[8], vertical_acceleration_var=v[2],
            heave_acceleration=y[0], heave_acceleration_var=v[0],
            pitch_acceleration=-y[1], pitch_acceleration_var=v[1],
            travel=(y[3], y[4]), travel_var=(v[3], v[4]),
            road=(y[5], y[6]), road_var=(v[5], v[6]),
            gyro_bias=(0.0, y[9]), roll_rate=wl[0], yaw_rate=wl[2], flags=flags)

    # -- batch -------------------------------------------------------------------------
    def run(self, imu: ImuSeries, speed=None, smooth: bool = False,
            longitudinal_acceleration=None) -> ModelEstimateSeries:
        """Feed every sample of ``imu`` through :meth:`update`; optionally smooth (RTS).

        ``speed`` and ``longitudinal_acceleration`` are optional arrays aligned with
        ``imu.t`` (see :meth:`update`). ``smooth=True`` runs filterpy's Rauch-Tung-Striebel
        backward pass over the accepted samples (not causal; memory grows with the series:
        17 x 17 per sample); the known longitudinal acceleration's response is taken out
        before it and put back after (the smoother itself has no input).
        """
        n = len(imu)
        sp = None if speed is None else np.broadcast_to(np.asarray(speed, float), (n,))
        la = (None if longitudinal_acceleration is None
              else np.broadcast_to(np.asarray(longitudinal_acceleration, float), (n,)))
        nis = np.full(n, np.nan)
        step_nis = np.full(n, np.nan)
        X = np.full((n, N_MODEL), np.nan)
        Ps = np.full((n, N_MODEL, N_MODEL), np.nan)
        flags = np.zeros(n, dtype=np.int64)
        self._recorder = [] if smooth else None
        rows = []
        try:
            for i in range(n):
                e = self.update(imu.t[i], imu.accel[i], imu.gyro[i],
                                speed=None if sp is None else sp[i],
                                longitudinal_acceleration=None if la is None else la[i])
                flags[i] = int(e.flags)
                nis[i] = self.consistency
                if i and not e.flags & Flags.REJECTED:
                    step_nis[i] = self._nis
                if not e.flags & Flags.REJECTED:
                    X[i], Ps[i] = self.kf.x[:, 0], self.kf.P
                    rows.append(i)
                elif rows:
                    X[i], Ps[i] = X[rows[-1]], Ps[rows[-1]]
            if smooth and len(rows) > 1:
                rec = self._recorder
                # filterpy's Fs[k], Qs[k] take step k to k+1: the next sample's prediction.
                Fs = np.array([r[0] for r in rec[1:]] + [np.eye(N_MODEL)])
                Qs = np.array([r[1] for r in rec[1:]] + [np.zeros((N_MODEL, N_MODEL))])
                xs = np.array([r[2] for r in rec])
                # The deterministic response c to the known input (c_{k+1} = F c_k + u_k):
                # x - c follows the input-free dynamics the smoother assumes.
                c = np.zeros_like(xs)
                for k in range(1, len(rec)):
                    u = rec[k][4]
                    c[k] = rec[k][0] @ c[k - 1]
                    if u is not None:
                        c[k, :8] += u
                Pp = np.array([r[3] for r in rec])
                xsm, Psm, _, _ = rts_smoother((xs - c)[:, :, None], Pp, Fs, Qs)
                X[rows], Ps[rows] = xsm[:, :, 0] + c, Psm
                # Rejected rows repeat the previous accepted row, as in the filtered output.
                for i in range(rows[0], n):
                    if flags[i] & Flags.REJECTED:
                        X[i], Ps[i] = X[i - 1], Ps[i - 1]
        finally:
            self._recorder = None
        out = self._series(np.asarray(imu.t, float), X, Ps, flags)
        out.consistency = nis
        out.innovation_nis = step_nis
        return out

    def _series(self, t, X, Ps, flags) -> ModelEstimateSeries:
        rows = self._output_rows()
        Y = X @ rows.T
        V = np.einsum("ij,njk,ik->ni", rows, Ps, rows)
        return ModelEstimateSeries(
            t=t, pitch=-X[:, PHI], pitch_rate=-X[:, PHID], vertical_acceleration=Y[:, 2],
            heave_acceleration=Y[:, 0], pitch_acceleration=-Y[:, 1], travel=Y[:, 3:5],
            road=Y[:, 5:7], pitch_var=Ps[:, PHI, PHI], pitch_rate_var=Ps[:, PHID, PHID],
            vertical_acceleration_var=V[:, 2], heave_acceleration_var=V[:, 0],
            pitch_acceleration_var=V[:, 1], travel_var=V[:, 3:5], road_var=V[:, 5:7],
            states=X, covariance=Ps, flags=flags, stats=self.stats.as_dict(),
            _rows=self._acc_rows.copy())


class _Steady:
    """A frozen steady-state step: ``F, Q``, the rear-road and IMU gains, the IMU
    innovation's inverse covariance (for the gate) and the converged covariance."""

    __slots__ = ("key", "F", "Q", "Kr", "Ki", "Si", "P", "var", "scale")

    def __init__(self, key, F, Q, Kr, Ki, Si, P, var):
        self.key, self.F, self.Q, self.Kr, self.Ki, self.Si = key, F, Q, Kr, Ki, Si
        self.P, self.var = P.copy(), var
        self.scale = float(np.max(np.abs(Ki)))


_BIASES = np.array([BG, BX, BZ, KX])


def _consider_biases(x, P, PHt, K, nu, S):
    """A Kalman update that leaves the sensor biases where they are (Schmidt's
    "consider" states): a road feature's transient is not a bias. With the biases' gain
    rows zeroed the gain is not the optimal one, so the covariance takes the general form
    ``P - K H P - P H' K' + K S K'`` (their variances and cross-covariances stay honest)."""
    K = K.copy()
    K[_BIASES] = 0.0
    KPHt = K @ PHt.T
    return x + K @ nu, P - KPHt - KPHt.T + K @ S @ K.T


def _inv3(S: np.ndarray) -> np.ndarray:
    """Inverse of a 3x3 matrix by cofactors (a LAPACK call costs more at this size)."""
    a, b, c, d, e, f, g, h, i = S.ravel().tolist()
    A, B, C = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * A + b * B + c * C
    return np.array([[A, c * h - b * i, b * f - c * e],
                     [B, a * i - c * g, c * d - a * f],
                     [C, b * g - a * h, a * e - b * d]]) / det


def _van_loan(A: np.ndarray, Qc: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ``F = e^{A dt}`` and ``Q = int_0^dt e^{A s} Qc e^{A^T s} ds`` (Van Loan, 1978)."""
    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A * dt
    M[:n, n:] = Qc * dt
    M[n:, n:] = A.T * dt
    with _single_threaded_blas():  # threads only stall a 30x30 exponential on a busy machine
        E = scipy.linalg.expm(M)
    F = E[n:, n:].T
    Q = F @ E[:n, n:]
    return F, 0.5 * (Q + Q.T)
