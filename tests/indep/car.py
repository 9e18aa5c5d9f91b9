"""The 4-DOF half car in absolute coordinates with gravity, and its own integrator.

Independent of ``halfcar.vehicle.model`` / ``halfcar.sim.solver`` / ``halfcar.sim.effects_sim``:
written from
the paper (Otkur et al., Table 3; eqs. 1-4 with the two corrections of the project's README:
the tyre is a spring ``+k_t (x - u)``, and eq. 4's ``l_2`` is ``l_r``).

Coordinates ``q = [x1, x2, x3, phi]``: front/rear axle and CoG heave (m, + up) measured from
where every spring is unstressed on a level road, and pitch (rad, + nose-up; the small-angle
geometry of the paper: the body sits at ``x3 + lf phi`` over the front axle and
``x3 - lr phi`` over the rear). Forces (+ up)::

    m1 x1'' = F_tyre_f - F_susp_f - m1 g
    m2 x2'' = F_tyre_r - F_susp_r - m2 g
    m3 x3'' = F_susp_f + F_susp_r - m3 g
    I3 phi'' = lf F_susp_f - lr F_susp_r - m3 a h          (a: braking deceleration)

with ``F_susp`` the spring + damper + friction force at compression
``delta_f = x1 - x3 - lf phi``, ``delta_r = x2 - x3 + lr phi`` and ``F_tyre`` the tyre force
at compression ``u - x``. Gravity, the static sag and the tyre preload are explicit: the
static equilibrium is found by a root-find of this force balance, and :class:`Motion` reports
the response about it (the paper's convention) as well as in absolute terms.

The integrator is scipy's DOP853 (adaptive, 8th order) at tight tolerances, restarted at
every kink of the road input (the bump's edges under each tyre, the ends of a contact
patch, the moment the car stops), so no step straddles a discontinuity of the input's slope.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import root

from .effects import Bump, Effects, damper_force, friction_force, spring_force, tyre_force

G = 9.80665  # m/s^2, standard gravity (the value the paper's era and REP-103 tools use)


@dataclass(frozen=True)
class Car:
    """Table 3 SUV (the paper), SI units. ``m3`` is the whole sprung mass (Section 3.3)."""

    m1: float = 100.0
    m2: float = 100.0
    m3: float = 1749.0
    I3: float = 5000.0
    kfs: float = 100_000.0
    krs: float = 200_000.0
    kft: float = 1_000_000.0
    krt: float = 1_000_000.0
    bf: float = 5000.0
    br: float = 5000.0
    lf: float = 1.4235
    lr: float = 1.4235

    @property
    def wheelbase(self) -> float:
        return self.lf + self.lr

    def with_(self, **changes) -> Car:
        d = dict(self.__dict__)
        unknown = set(changes) - set(d)
        if unknown:
            raise ValueError(f"unknown car parameter(s) {sorted(unknown)}")
        d.update(changes)
        return Car(**d)

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass(frozen=True)
class Path:
    """Where the front tyre is: ``x(t) = x0 + v0 t - a t^2 / 2`` until the car stops."""

    x0: float
    v0: float
    decel: float = 0.0

    @property
    def t_stop(self) -> float:
        return self.v0 / self.decel if self.decel > 0 else np.inf

    def position(self, t):
        tm = min(t, self.t_stop) if np.ndim(t) == 0 else np.minimum(t, self.t_stop)
        return self.x0 + self.v0 * tm - 0.5 * self.decel * tm * tm

    def speed(self, t):
        if np.ndim(t) == 0:
            return self.v0 - self.decel * t if t < self.t_stop else 0.0
        return np.where(np.asarray(t) < self.t_stop, self.v0 - self.decel * np.asarray(t), 0.0)

    def time_at(self, x: float) -> float:
        """When the front tyre reaches ``x`` (inf if it never does)."""
        d = x - self.x0
        if self.decel == 0:
            return d / self.v0
        disc = self.v0 * self.v0 - 2.0 * self.decel * d
        return (self.v0 - np.sqrt(disc)) / self.decel if disc >= 0 else np.inf


class _Model:
    """Right-hand side of the car with its effects (floats for the integrator, or arrays)."""

    def __init__(self, car: Car, fx: Effects, bump: Bump, path: Path, ride=(0.0, 0.0)):
        self.c, self.fx, self.bump, self.path = car, fx, bump, path
        self.ride = ride  # static suspension compression (m), the cubic's centre
        lo, hi = bump.kinks(fx.patch_length)[0], bump.kinks(fx.patch_length)[-1]
        self.span = (lo, hi)

    def road(self, x):
        """Height and slope d/dx under a tyre at ``x`` (zero off the bump: skip the maths)."""
        if np.ndim(x) == 0 and not (self.span[0] <= x <= self.span[1]):
            return 0.0, 0.0
        return self.bump.height_slope(x, self.fx.patch_length)

    def braking(self, t):
        """Braking deceleration at ``t`` (0 once the car has stopped)."""
        if self.fx.decel == 0:
            return 0.0 * t
        return np.where(np.asarray(t) < self.path.t_stop, self.fx.decel, 0.0) if np.ndim(t) \
            else (self.fx.decel if t < self.path.t_stop else 0.0)

    def forces(self, t, y):
        """Suspension forces on the body, tyre forces on the axles, and the accelerations."""
        c, fx = self.c, self.fx
        x1, x2, x3, ph, v1, v2, v3, w = y
        xf = self.path.position(t)
        v = self.path.speed(t)
        uf, sf = self.road(xf)
        ur, sr = self.road(xf - c.wheelbase)
        df, dr = x1 - x3 - c.lf * ph, x2 - x3 + c.lr * ph
        ddf, ddr = v1 - v3 - c.lf * w, v2 - v3 + c.lr * w
        stop, knee = (fx.bump_stop_gap, fx.bump_stop_k), (fx.damper_knee, fx.damper_knee_ratio)
        Ff = (spring_force(c.kfs, fx.cubic_front, df, self.ride[0], *stop)
              + damper_force(c.bf, fx.rebound_ratio, ddf, *knee)
              + friction_force(fx.friction_front, fx.friction_eps, ddf))
        Fr = (spring_force(c.krs, fx.cubic_rear, dr, self.ride[1], *stop)
              + damper_force(c.br, fx.rebound_ratio, ddr, *knee)
              + friction_force(fx.friction_rear, fx.friction_eps, ddr))
        Tf = tyre_force(c.kft, fx.tyre_damping_front, uf - x1, sf * v - v1, fx.unilateral_tyre)
        Tr = tyre_force(c.krt, fx.tyre_damping_rear, ur - x2, sr * v - v2, fx.unilateral_tyre)
        a = self.braking(t)
        acc = ((Tf - Ff) / c.m1 - G, (Tr - Fr) / c.m2 - G, (Ff + Fr) / c.m3 - G,
               (c.lf * Ff - c.lr * Fr - c.m3 * a * fx.cg_height) / c.I3)
        return (Ff, Fr), (Tf, Tr), (uf, ur), acc

    def rhs(self, t, y):
        *_, acc = self.forces(t, y.tolist())
        return [y[4], y[5], y[6], y[7], *acc]


def _equilibrium(model: _Model, t: float) -> np.ndarray:
    """Positions where every force balances at time ``t`` (velocities zero, level road)."""
    c = model.c
    # A first guess from the springs in series (exact for the linear car without braking).
    guess = np.array([-(c.m1 + c.m3 * c.lr / c.wheelbase) * G / c.kft,
                      -(c.m2 + c.m3 * c.lf / c.wheelbase) * G / c.krt, -0.1, 0.0])

    def residual(q):
        return model.rhs(t, np.concatenate([q, np.zeros(4)]))[4:]

    sol = root(residual, guess, method="hybr", options={"xtol": 1e-14})
    # "Not making progress" at machine precision is fine: judge by the force balance itself.
    worst = float(np.max(np.abs(residual(sol.x))))
    if worst > 1e-9:
        raise RuntimeError(f"no static equilibrium found ({sol.message}; residual {worst:.2e})")
    return sol.x


@dataclass
class Motion:
    """The car's motion on a fine uniform time grid.

    q, qd, qdd : (4, N) absolute ``[x1, x2, x3, phi]`` and derivatives (see module doc).
    q_static : (4,) static equilibrium at t = 0 (braked, if braking); ``q - q_static`` is the
        response about equilibrium, the paper's (and ``halfcar.simulate``'s) convention.
    road : (2, N) road input under the front and rear tyre (patch mean if enveloping).
    tyre : (2, N) tyre forces (N, preload included); zero while a wheel is off the road.
    ax : (N,) longitudinal acceleration of the car (m/s^2, + forward).
    pitch_rest : pitch of the car at rest, unbraked (rad): the body frame a phone is
        mounted "level" in (``phi - pitch_rest`` is the attitude it sees).
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    q_static: np.ndarray
    road: np.ndarray
    tyre: np.ndarray
    ax: np.ndarray
    front_position: np.ndarray
    pitch_rest: float = 0.0
    meta: dict = field(default_factory=dict)

    @property
    def about_static(self) -> np.ndarray:
        """(N, 8) states about the static equilibrium, ordered as ``halfcar``'s states."""
        return np.concatenate([self.q - self.q_static[:, None], self.qd]).T

    @property
    def airborne(self) -> bool:
        """True if a tyre carried no load at some time (the wheel left the road)."""
        return bool(np.any(self.tyre <= 0.0))


def integrate(car: Car, effects: Effects | None = None, bump: Bump | None = None, *,
              speed: float, t_bump: float, duration: float, rate: float = 2000.0,
              rtol: float = 1e-10, atol: float = 1e-12) -> Motion:
    """Drive ``car`` over ``bump``: the front tyre meets the bump's start at ``t_bump``.

    ``speed`` is the speed at that moment (m/s); with braking the car started faster, at
    ``speed + decel * t_bump``, and is braked to a stop. The output grid is
    ``0, 1/rate, ..., duration``.
    """
    fx = effects or Effects()
    bump = bump or Bump()
    if not (speed > 0 and duration > 0 and rate > 0):
        raise ValueError(f"speed, duration and rate must be > 0; got {speed}, {duration}, {rate}")
    v0 = speed + fx.decel * t_bump
    path = Path(bump.start - (v0 * t_bump - 0.5 * fx.decel * t_bump**2), v0, fx.decel)
    # Ride height: the static compression of the unbraked car, where the cubic is centred.
    at_rest = _Model(car, Effects(), bump, Path(path.x0, v0))
    q_rest = _equilibrium(at_rest, 0.0)
    ride = (q_rest[0] - q_rest[2] - car.lf * q_rest[3], q_rest[1] - q_rest[2] + car.lr * q_rest[3])
    model = _Model(car, fx, bump, path, ride)
    q0 = _equilibrium(model, 0.0)

    n = int(round(duration * rate)) + 1
    t = np.arange(n) / rate
    kinks = [path.time_at(k) for k in bump.kinks(fx.patch_length)]
    kinks += [path.time_at(k + car.wheelbase) for k in bump.kinks(fx.patch_length)]
    kinks.append(path.t_stop)
    edges = [0.0] + sorted(k for k in kinks if 0 < k < t[-1]) + [float(t[-1])]
    y = np.concatenate([q0, np.zeros(4)])
    Y = np.empty((8, n))
    nfev = 0
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        if b <= a:
            continue
        inside = (t >= a) & (t < b) if b < t[-1] else (t >= a)
        sol = solve_ivp(model.rhs, (a, b), y, method="DOP853", rtol=rtol, atol=atol,
                        dense_output=True)
        if not sol.success:
            raise RuntimeError(f"integration failed on [{a:.4f}, {b:.4f}] s: {sol.message}")
        nfev += sol.nfev
        Y[:, inside] = sol.sol(t[inside])
        y = sol.y[:, -1]
    _, tyres, road, acc = model.forces(t, Y)
    ax = -np.asarray(model.braking(t), float) * np.ones(n)
    return Motion(t=t, q=Y[:4], qd=Y[4:], qdd=np.array(acc), q_static=q0, road=np.array(road),
                  tyre=np.array(tyres), ax=ax, front_position=path.position(t),
                  pitch_rest=float(q_rest[3]),
                  meta={"nfev": nfev, "v0": v0, "segments": len(edges) - 1, "ride": ride})
