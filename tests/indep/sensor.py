"""A phone-like IMU chain of its own: what the sensor makes of the car's motion.

Independent of ``halfcar.sim.imu`` (and of the project's sensor model): the rigid-body kinematics
at the lever arm are written here, exact in the pitch angle, and the chain is

1. the specific force and angular rate at the IMU point, in the IMU's (tilted) frame;
2. the sensor's internal analog low-pass (2nd order, cutoff ``fc``, damping ``zeta``;
   ``fc = None``: none), run on the motion's fine grid (its exact discretisation for an input
   linear between grid points, ``scipy.signal.cont2discrete(..., 'foh')``);
3. point sampling at the true sampling instants ``k / rate + phase + jitter`` (linear
   interpolation of the fine grid, which is >= 2 kHz);
4. scale error and bias per axis, white noise, dropped samples;
5. stamps = sampling instants + a constant latency (the clock the bag holds);
6. an orientation output from a fusion filter that lags the true attitude by a first-order
   lag of time constant ``fusion_lag`` (no orientation when None).

REP-103: x forward, y left, z up, a level IMU at rest reads +g on z; the model's pitch ``phi``
is + nose-up, so the IMU's rotation about +y is ``-phi`` and a level gyro reads ``-phi'``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy import signal

from .car import G, Motion
from .effects import Effects


@dataclass(frozen=True)
class SensorChain:
    """One phone's sensor chain. Every field may vary by drive (see :meth:`drawn`).

    rate : nominal output rate (Hz). cutoff : internal low-pass cutoff (Hz) or None.
    zeta : damping ratio of the low-pass (0.707: Butterworth).
    jitter : std of the sampling instants about the nominal grid (s).
    drop : probability that a sample is lost. latency : stamp minus sampling instant (s).
    accel_noise, gyro_noise : white-noise std (m/s^2, rad/s).
    accel_bias, gyro_bias : std of the per-drive constant biases (drawn per axis).
    accel_scale : std of the per-axis scale error (1 + e).
    fusion_lag : time constant (s) of the orientation output's lag, or None (no orientation).
    random_phase : the sampling grid starts at a random fraction of a period (a phone is not
        synchronised with the drive); False: at exactly ``k / rate``.
    """

    name: str
    rate: float
    cutoff: float | None = 20.0
    zeta: float = 0.707
    jitter: float = 0.004
    drop: float = 0.02
    latency: float = 0.0
    accel_noise: float = 0.03
    gyro_noise: float = 0.003
    accel_bias: float = 0.05
    gyro_bias: float = 0.003
    accel_scale: float = 0.01
    fusion_lag: float | None = 0.15
    random_phase: bool = True

    def drawn(self, rng: np.random.Generator) -> SensorChain:
        """This chain with its cutoff varied by drive (x 0.85 .. 1.15)."""
        factor = rng.uniform(0.85, 1.15)  # drawn always: an ablation keeps the other draws
        if self.cutoff is None:
            return self
        return replace(self, cutoff=float(self.cutoff * factor))


#: Ideal: the true values at the nominal instants (for the solver-agreement test).
IDEAL = SensorChain("ideal", 100.0, cutoff=None, jitter=0.0, drop=0.0, accel_noise=0.0,
                    gyro_noise=0.0, accel_bias=0.0, gyro_bias=0.0, accel_scale=0.0,
                    fusion_lag=None, random_phase=False)
#: The chains of the hit-rate set.
CHAINS = {
    # A phone at 10 Hz with its ~20 Hz internal low-pass (the case).
    "phone10_lpf20": SensorChain("phone10_lpf20", 10.0, cutoff=20.0),
    # The same phone with a 15 Hz low-pass and a stamp latency.
    "phone10_lpf15": SensorChain("phone10_lpf15", 10.0, cutoff=15.0, latency=0.02),
    # The same phone with no internal low-pass at all (point samples of the true signal).
    "phone10_nolpf": SensorChain("phone10_nolpf", 10.0, cutoff=None),
    # A phone at 100 Hz: 40 Hz low-pass, finer jitter, less noise per sample.
    "phone100_lpf40": SensorChain("phone100_lpf40", 100.0, cutoff=40.0, jitter=0.0008,
                                  drop=0.01, accel_noise=0.02, gyro_noise=0.002,
                                  fusion_lag=0.1),
    # A phone at 100 Hz whose low-pass sits right on the wheel hop (15 Hz).
    "phone100_lpf15": SensorChain("phone100_lpf15", 100.0, cutoff=15.0, jitter=0.0008,
                                  drop=0.01, accel_noise=0.02, gyro_noise=0.002,
                                  fusion_lag=0.1),
}


def true_imu(motion: Motion, fx: Effects):
    """Specific force (N, 3) and angular rate (N, 3) in the IMU frame, and its pitch (N,).

    Angles are about the car at rest (:attr:`Motion.pitch_rest`): a phone is mounted with
    the car standing, so "level" is level then.

    The IMU point sits at the lever arm ``(sensor_x, sensor_z)`` from the CoG. In the world
    (x forward, z up) it is at ``X = Xc + rx cos(phi) - rz sin(phi)``,
    ``Z = Zc + rx sin(phi) + rz cos(phi)``; twice differentiated, plus gravity, that is the
    specific force, which is then resolved along the body axes (body x points at
    ``(cos phi, sin phi)``) and turned by the mount's pitch.
    """
    # The phone was mounted with the car at rest: its body frame is level at that pitch.
    ph, w, al = motion.q[3] - motion.pitch_rest, motion.qd[3], motion.qdd[3]
    rx, rz = fx.sensor_x, fx.sensor_z
    c, s = np.cos(ph), np.sin(ph)
    ax_w = motion.ax + rx * (-s * al - c * w * w) + rz * (-c * al + s * w * w)
    az_w = motion.qdd[2] + rx * (c * al - s * w * w) + rz * (-s * al - c * w * w) + G
    fbx = ax_w * c + az_w * s
    fbz = -ax_w * s + az_w * c
    th = fx.sensor_tilt  # about +y: the IMU's x axis is (cos th, -sin th) in body (x, z)
    f = np.stack([fbx * np.cos(th) - fbz * np.sin(th), np.zeros_like(fbx),
                  fbx * np.sin(th) + fbz * np.cos(th)], axis=1)
    gyro = np.stack([np.zeros_like(w), -w, np.zeros_like(w)], axis=1)
    return f, gyro, -ph + th


def lowpass(t: np.ndarray, x: np.ndarray, cutoff: float | None, zeta: float) -> np.ndarray:
    """The sensor's analog 2nd-order low-pass on a uniform fine grid, from rest at x[0]."""
    if cutoff is None:
        return x
    wn = 2 * np.pi * cutoff
    dt = float(t[1] - t[0])
    b, a, _ = signal.cont2discrete(([wn * wn], [1.0, 2 * zeta * wn, wn * wn]), dt, method="foh")
    b, a = np.ravel(b), np.ravel(a)
    zi = signal.lfilter_zi(b, a)
    return np.stack([signal.lfilter(b, a, col, zi=zi * col[0])[0] for col in x.T], axis=1)


@dataclass
class Samples:
    """What the phone reports: stamps (s), accel (N, 3), gyro (N, 3), orientation (N, 4)|None.

    ``truth`` holds the noiseless values at the same instants (before bias, scale and noise,
    after the low-pass) and the chain actually used.
    """

    stamps: np.ndarray
    accel: np.ndarray
    gyro: np.ndarray
    orientation: np.ndarray | None
    truth: dict


def measure(motion: Motion, fx: Effects, chain: SensorChain, seed: int = 0,
            t_start: float = 0.0) -> Samples:
    """Run ``chain`` on ``motion``: the phone's samples, seeded."""
    rng = np.random.default_rng(seed)
    chain = chain.drawn(rng)
    f, gyro, pitch = true_imu(motion, fx)
    t = motion.t
    f_lp = lowpass(t, f, chain.cutoff, chain.zeta)
    g_lp = lowpass(t, gyro, chain.cutoff, chain.zeta)
    # Every draw is made whatever the chain, so that two chains differing in one field (an
    # ablation) see the same phase, jitter, drops, biases and noise.
    nominal = np.arange(t_start, t[-1] - 0.05 - 1.0 / chain.rate, 1.0 / chain.rate)
    phase = rng.uniform(0, 1.0 / chain.rate) * chain.random_phase
    jitter = rng.standard_normal(nominal.size) * chain.jitter
    inst = np.sort(np.clip(nominal + phase + jitter, t[0], t[-1]))
    keep = rng.random(inst.size) >= chain.drop
    inst = inst[keep]

    def at(y):
        return np.stack([np.interp(inst, t, col) for col in y.T], axis=1)

    acc_true, gyr_true = at(f_lp), at(g_lp)
    scale = 1.0 + rng.normal(0.0, chain.accel_scale, 3)
    acc = (acc_true * scale + rng.normal(0.0, chain.accel_bias, 3)
           + rng.normal(0.0, chain.accel_noise, acc_true.shape))
    gyr = (gyr_true + rng.normal(0.0, chain.gyro_bias, 3)
           + rng.normal(0.0, chain.gyro_noise, gyr_true.shape))
    quat = None
    if chain.fusion_lag is not None:
        # First-order lag of the attitude angle (the fusion filter trusting its gyro).
        lag = signal.lfilter(*_first_order(chain.fusion_lag, float(t[1] - t[0])), pitch,
                             zi=[pitch[0] * _first_order_zi(chain.fusion_lag,
                                                            float(t[1] - t[0]))])[0]
        a = np.interp(inst, t, lag)
        quat = np.stack([np.zeros_like(a), np.sin(a / 2), np.zeros_like(a), np.cos(a / 2)], 1)
    return Samples(stamps=inst + chain.latency, accel=acc, gyro=gyr, orientation=quat,
                   truth={"accel": acc_true, "gyro": gyr_true, "instants": inst,
                          "chain": chain, "pitch": np.interp(inst, t, pitch)})


def _first_order(tau: float, dt: float):
    k = np.exp(-dt / tau)
    return [1.0 - k], [1.0, -k]


def _first_order_zi(tau: float, dt: float) -> float:
    return float(np.exp(-dt / tau))
