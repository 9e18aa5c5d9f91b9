"""An extra mode the library lacks: a mass on a compliant mount on the body (tests/indep).

Written from the physics, independently of ``halfcar``'s effect of the same idea (the user's
plug-in of docs/effects.md, ``docs/examples/engine_mount.py``): a mass ``m`` (not part of the
body's ``m3``) hangs on a spring ``k = m (2 pi f)^2`` and a dashpot ``c = 2 zeta m 2 pi f`` at
``x`` ahead of the CoG. Absolute coordinates with gravity, as :mod:`indep.car`: the mass's
height ``y`` (m, + up; the mount unstressed at ``y = x3 + x phi``) and its rate are two states
after the car's eight. The mount pushes the mass up by ``F = k (x3 + x phi - y) + c (...)'``
(its weight included) and the body down by the same ``F`` at ``x``::

    m y''  = F - m g
    m3 x3'' = ... - F          I3 phi'' = ... - x F

Integrated by scipy's DOP853 at tight tolerances from the static equilibrium (a root-find
of the ten forces), restarted at the road's kinks like :func:`indep.car.integrate`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import root

from .car import Car, G, Motion, Path, _equilibrium, _Model
from .effects import Bump, Effects


@dataclass(frozen=True)
class Mount:
    """The mounted mass: ``mass`` (kg), natural frequency ``freq`` (Hz) of the mass on its
    mount (body held still), damping ratio ``zeta``, position ``x`` (m ahead of the CoG)."""

    mass: float = 120.0
    freq: float = 3.0
    zeta: float = 0.15
    x: float = 1.2

    @property
    def k(self) -> float:
        return self.mass * (2 * np.pi * self.freq) ** 2

    @property
    def c(self) -> float:
        return 2 * self.zeta * self.mass * 2 * np.pi * self.freq


class _MountModel(_Model):
    def __init__(self, car, fx, bump, path, ride, mount: Mount):
        super().__init__(car, fx, bump, path, ride)
        self.mount = mount

    def mount_force(self, y):
        """Force (N, + up on the mass) of the mount on the mass."""
        x3, ph, v3, w = y[2], y[3], y[6], y[7]
        m = self.mount
        return m.k * (x3 + m.x * ph - y[8]) + m.c * (v3 + m.x * w - y[9])

    def accelerations(self, t, y):
        *_, acc = self.forces(t, y[:8])
        F = self.mount_force(y)
        a1, a2, a3, aphi = acc
        return (a1, a2, a3 - F / self.c.m3, aphi - self.mount.x * F / self.c.I3,
                F / self.mount.mass - G)

    def rhs(self, t, y):
        y = list(y)
        a1, a2, a3, aphi, am = self.accelerations(t, y)
        return [y[4], y[5], y[6], y[7], a1, a2, a3, aphi, y[9], am]


def integrate_with_mount(car: Car, mount: Mount, bump: Bump | None = None, *, speed: float,
                         t_bump: float, duration: float, rate: float = 2000.0,
                         rtol: float = 1e-10, atol: float = 1e-12) -> Motion:
    """Drive ``car`` with ``mount`` over ``bump`` at constant ``speed`` (m/s); the front tyre
    meets the bump's start at ``t_bump``. The car's :class:`Motion` (its ``qdd`` with the
    mount's reaction; ``meta["mount_y"]`` the mass's height about its static one)."""
    bump = bump or Bump()
    fx = Effects()
    path = Path(bump.start - speed * t_bump, speed)
    q_rest = _equilibrium(_Model(car, fx, bump, path), 0.0)
    ride = (q_rest[0] - q_rest[2] - car.lf * q_rest[3], q_rest[1] - q_rest[2] + car.lr * q_rest[3])
    model = _MountModel(car, fx, bump, path, ride, mount)

    def residual(p):
        y = np.concatenate([p[:4], np.zeros(4), p[4:], [0.0]])
        return np.asarray(model.rhs(0.0, y))[[4, 5, 6, 7, 9]]

    # the car's own rest with the mass's weight on the body, the mass sagged on its mount
    guess = np.concatenate([q_rest, [q_rest[2] + mount.x * q_rest[3] - mount.mass * G / mount.k]])
    sol = root(residual, guess, method="hybr", options={"xtol": 1e-14})
    worst = float(np.max(np.abs(residual(sol.x))))
    if worst > 1e-9:
        raise RuntimeError(f"no static equilibrium with the mount ({sol.message}; {worst:.2e})")
    n = int(round(duration * rate)) + 1
    t = np.arange(n) / rate
    kinks = [path.time_at(k) for k in bump.kinks(0.0)]
    kinks += [path.time_at(k + car.wheelbase) for k in bump.kinks(0.0)]
    edges = [0.0] + sorted(k for k in kinks if 0 < k < t[-1]) + [float(t[-1])]
    y = np.concatenate([sol.x[:4], np.zeros(4), sol.x[4:], [0.0]])
    Y = np.empty((10, n))
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        inside = (t >= a) & (t < b) if b < t[-1] else (t >= a)
        s = solve_ivp(model.rhs, (a, b), y, method="DOP853", rtol=rtol, atol=atol,
                      dense_output=True)
        if not s.success:
            raise RuntimeError(f"integration failed on [{a:.4f}, {b:.4f}] s: {s.message}")
        Y[:, inside] = s.sol(t[inside])
        y = s.y[:, -1]
    _, tyres, road, _ = model.forces(t, Y[:8])
    acc = model.accelerations(t, Y)
    return Motion(t=t, q=Y[:4], qd=Y[4:8], qdd=np.array(acc[:4]), q_static=sol.x[:4],
                  road=np.array(road), tyre=np.array(tyres), ax=np.zeros(n),
                  front_position=path.position(t), pitch_rest=float(sol.x[3]),
                  meta={"mount_y": Y[8] - sol.x[4], "ride": ride})
