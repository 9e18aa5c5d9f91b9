"""A mass on a compliant mount: an extra mode the half-car lacks (docs/effects.md)."""
import numpy as np

from halfcar.effects import Effect, EffectParameter


class EngineMount(Effect):
    """A mass m on a rubber mount at x ahead of the CoG, tuned to f Hz, damping ratio zeta.

    The mass is not part of the body's m3. Its displacement w about static and its rate are
    two extra states; with the body's height there, b = x3 + x phi, the mount accelerates
    the mass by w'' = (2 pi f)^2 (b - w) + 2 zeta (2 pi f) (b' - w') and pushes the body
    down by m w'' at x (heave and pitch moment).
    """

    name = "engine_mount"
    n_states = 2                                  # [w, w'] of the mass
    parameters = {
        "mass": EffectParameter(80.0, 0.0, 1000.0, "kg", "mounted mass (0: no mount)"),
        "freq": EffectParameter(4.0, 0.5, 20.0, "Hz", "frequency of the mass on its mount",
                                off=4.0),
        "zeta": EffectParameter(0.2, 0.01, 2.0, "1", "damping ratio of the mount", off=0.2),
        "x": EffectParameter(1.2, -3.0, 3.0, "m", "position ahead of the CoG", off=1.2,
                             fit=False),
    }

    def _accel(self, ctx, q, qdot, z):
        # (B, N): the mass's acceleration from the mount's stretch and its rate
        v = ctx.v
        om = 2 * np.pi * v["freq"]
        b = q[..., 2] + v["x"] * q[..., 3]
        bd = qdot[..., 2] + v["x"] * qdot[..., 3]
        return om**2 * (b - z[..., 0]) + 2 * v["zeta"] * om * (bd - z[..., 1])

    def state_derivative(self, ctx, t, q, qdot, u, udot, z):
        return np.stack([z[..., 1], self._accel(ctx, q, qdot, z)], axis=-1)   # (B, N, 2)

    def force(self, ctx, t, q, qdot, u, udot, z=None):
        F = ctx.v["mass"] * self._accel(ctx, q, qdot, z)                     # (B, N)
        zero = np.zeros_like(F)
        return np.stack([zero, zero, -F, -ctx.v["x"] * F], axis=-1)         # (B, N, 4)
