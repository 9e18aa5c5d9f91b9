"""Generic families of effects: whole classes of a real car's unknowns, each a few parameters.

Not the named mechanisms of :mod:`halfcar.effects.library` but shapes a residual can be
described by when no mechanism fits (issue 18, item 5): a damper curve fitted as a function
of the rate (digressive or progressive, compression and rebound apart) and an extra mode, a
mass on a mount at a fitted position. Same base class, same hooks, same fitting.

Opt-in (``opt_in = True``): registered with the library, usable by name (in
``--candidates``, ``--add`` or a scenario's ``effects:``), but not in the default list
of diagnosis candidates (:func:`halfcar.effects.available_effects`): each would add its
screening to every diagnosis and overlap the library's mechanisms (a damper curve imitates
``damper_asymmetry``).
"""

from __future__ import annotations

import numpy as np

from halfcar.effects.base import (
    Context,
    Effect,
    EffectParameter,
    suspension_compression,
    suspension_forces,
)
from halfcar.effects.registry import register_effect


def _softplus(x, width):
    """``width * log(1 + exp(x / width))``: ``max(x, 0)`` rounded over ``width``."""
    return width * np.logaddexp(0.0, x / width)


@register_effect
class DamperCurve(Effect):
    """The damper's force as a piecewise-linear function of its rate, with a rounded knee.

    With compression rate ``v`` (+ compressing) and the model's coefficient ``b`` (``bf`` or
    ``br``) the force is ``b v`` below the knee ``|v| < v_knee`` and has slope ``r_c b`` above
    it in compression, ``r_r b`` in rebound: ``b v + (r_c - 1) b s(v - v_knee)
    - (r_r - 1) b s(-v - v_knee)`` with ``s`` the knee rounded over ``0.2 v_knee`` (a
    softplus). ``r < 1`` is a digressive valve (blow-off), ``r > 1`` a progressive one; both
    at 1 is the linear damper. One curve for both axles.
    """

    name = "damper_curve"
    opt_in = True
    parameters = {
        "r_compression": EffectParameter(0.5, 0.05, 5.0, "1",
                                         "slope above the knee / b, compression", off=1.0),
        "r_rebound": EffectParameter(0.5, 0.05, 5.0, "1",
                                     "slope above the knee / b, rebound", off=1.0),
        "v_knee": EffectParameter(0.1, 0.01, 1.0, "m/s", "rate where the slope changes",
                                  off=0.1),
    }

    def force(self, ctx: Context, t, q, qdot, u, udot, z=None):
        """Generalised forces of :meth:`suspension_force` at the current suspension rates."""
        return suspension_forces(ctx, self.suspension_force(ctx, None,
                                                            suspension_compression(ctx, qdot)))

    def suspension_force(self, ctx: Context, d, v):
        """Extra damper force (N) past the knee ``v_knee`` (slope ratios ``r_compression``,
        ``r_rebound``).
        """
        b = ctx.pair("bf", "br", "p")
        vk = ctx.v["v_knee"][..., None]
        rc, rr = ctx.v["r_compression"][..., None], ctx.v["r_rebound"][..., None]
        w = 0.2 * vk
        return b * ((rc - 1.0) * _softplus(v - vk, w) - (rr - 1.0) * _softplus(-v - vk, w))

    # no max_step: the 2 ms force step is 0.3-0.4 % off at knees of 0.01-0.1 m/s with
    # slopes of 0.3 b (halfcar.sim.force_step.force_step_error), under its 0.5 % warning


@register_effect
class MountedMass(Effect):
    """An extra mode: a mass ``m`` on a compliant mount at ``x`` ahead of the CoG.

    The mass (an engine, a battery, a spare wheel; not part of the body's ``m3``) has its
    own natural frequency ``f`` and damping ratio ``zeta`` on the mount. Its displacement
    ``w`` about static and its rate are two extra states; with the body's height at the
    mount ``b = x3 + x phi`` the mass accelerates by ``w'' = (2 pi f)^2 (b - w) +
    2 zeta (2 pi f) (b' - w')`` and the mount pushes the body down by ``m w''`` at ``x``
    (heave and a pitch moment ``-x m w''``). Alone on a fixed body it rings at
    ``f sqrt(1 - zeta^2)``; on the car, with the body's reduced mass.
    """

    name = "mounted_mass"
    opt_in = True
    n_states = 2
    parameters = {
        "mass": EffectParameter(80.0, 0.0, 1000.0, "kg", "mounted mass (0: none)"),
        "freq": EffectParameter(4.0, 0.5, 20.0, "Hz", "frequency of the mass on its mount",
                                off=4.0),
        "zeta": EffectParameter(0.2, 0.01, 2.0, "1", "damping ratio of the mount", off=0.2),
        "x": EffectParameter(0.0, -3.0, 3.0, "m", "mount position ahead of the CoG"),
    }

    def _accel(self, ctx: Context, q, qdot, z):
        v = ctx.v
        om = 2 * np.pi * v["freq"]
        b = q[..., 2] + v["x"] * q[..., 3]
        bd = qdot[..., 2] + v["x"] * qdot[..., 3]
        return om**2 * (b - z[..., 0]) + 2 * v["zeta"] * om * (bd - z[..., 1])

    def state_derivative(self, ctx: Context, t, q, qdot, u, udot, z):
        """``[rate, acceleration]`` of the mounted mass's own displacement."""
        return np.stack([z[..., 1], self._accel(ctx, q, qdot, z)], axis=-1)

    def force(self, ctx: Context, t, q, qdot, u, udot, z=None):
        """Reaction of the mounted mass on the body: ``-m a`` (N) and its moment ``-x m a`` (N
        m).
        """
        F = ctx.v["mass"] * self._accel(ctx, q, qdot, z)
        zero = np.zeros_like(F)
        return np.stack([zero, zero, -F, -ctx.v["x"] * F], axis=-1)
