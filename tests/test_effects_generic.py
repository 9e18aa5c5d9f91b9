"""Generic effect families (halfcar.effects.generic): closed forms of their physics.

``damper_curve``: the force-rate curve it adds is the piecewise-linear one its docstring
states (slopes b below the knee, r b above, compression and rebound apart); ``mounted_mass``:
the mass rings at the frequency of a mass on a spring against the body's reduced mass, and
its position sets the pitch moment (``-x F``). Both are opt-in: not among the default
diagnosis candidates, known once named.
"""

import numpy as np
import pytest

from halfcar.effects import Context, available_effects, effect_class, get_effect
from halfcar.loop.lab import candidate_names
from halfcar.roads.profiles import FlatRoad
from halfcar.sim.effects_sim import simulate_effects
from halfcar.vehicle.params import VehicleParams


def test_generic_families_are_opt_in():
    effect_class("mounted_mass")  # registered (imported) now, and still:
    assert "damper_curve" not in available_effects()  # not a default candidate
    assert effect_class("damper_curve").name == "damper_curve"  # but known once named
    mm, dc = candidate_names("mounted_mass:x=1.0,damper_curve")
    assert dc == "damper_curve" and mm.name == "mounted_mass" and mm.values["x"] == 1.0


def test_damper_curve_is_piecewise_linear_with_the_stated_slopes():
    p = VehicleParams()
    eff = get_effect("damper_curve", r_compression=0.4, r_rebound=2.5, v_knee=0.1)
    ctx = Context(p={k: np.array([[float(getattr(p, k))]]) for k in ("bf", "br", "lf", "lr")},
                  v=eff.bind(1))
    v = np.linspace(-1.0, 1.0, 2001)
    V = np.stack([v, v], axis=-1)[None]  # (1, N, 2)
    F = eff.suspension_force(ctx, None, V)[0, :, 0] + float(p.bf) * v  # total damper force
    b = float(p.bf)
    slope = np.gradient(F, v)
    # below the knee: b (within the rounding: 3.5 widths off the knee the slope is 3 % off)
    assert np.allclose(slope[np.abs(v) < 0.03], b, rtol=0.05)
    assert np.allclose(slope[np.abs(v) < 0.005], b, rtol=0.02)
    assert np.allclose(slope[v > 0.3], 0.4 * b, rtol=1e-3)  # compression above: r_c b
    assert np.allclose(slope[v < -0.3], 2.5 * b, rtol=1e-3)  # rebound above: r_r b
    # the asymptotes meet at the knee: F = b v_k + r_c b (v - v_k) far out
    far = v > 0.5
    np.testing.assert_allclose(F[far], b * 0.1 + 0.4 * b * (v[far] - 0.1), rtol=2e-3)
    assert np.all(F * v >= 0)  # a damper only dissipates
    # at the off values (both slopes b): the linear model exactly
    off = simulate_effects(p, None, effects=[effect_class("damper_curve").off()])
    np.testing.assert_allclose(off.pitch, simulate_effects(p, None).pitch, atol=1e-12)


@pytest.mark.parametrize("x", [0.0, 1.5])
def test_mounted_mass_rings_at_its_closed_form_frequency(x):
    cls = effect_class("mounted_mass")
    p = VehicleParams()
    m, f, zeta = 50.0, 4.0, 0.03

    class Released(cls):
        name = f"mounted_mass_released_{int(x * 10)}"

        def initial_state(self, ctx):
            return np.tile([0.01, 0.0], (ctx.batch, 1))

    r = simulate_effects(p, FlatRoad(), 10.0, [Released(mass=m, freq=f, zeta=zeta, x=x)],
                         duration=3.0, rate=1000, x0=0.0, s0=np.zeros(8), max_step=0.001)
    body = r.states[0, :, 2] + x * r.states[0, :, 3]
    w = r.extra_states[0, :, 0] - body
    cross = r.t[1:][np.diff(np.sign(w)) != 0]
    fd = 1.0 / (2 * np.mean(np.diff(cross[:8])))
    # against the body: its inertia at the mount, heave and pitch (1/m3 + x^2/I3)
    m_body = 1.0 / (1.0 / float(p.m3) + x**2 / float(p.I3))
    mu = m * m_body / (m + m_body)
    want = np.sqrt(m * (2 * np.pi * f) ** 2 / mu) / (2 * np.pi) * np.sqrt(1 - zeta**2)
    assert fd == pytest.approx(want, rel=0.03)
    # the mount's force acts at x: the pitch moment is x times the heave force (both -F)
    np.testing.assert_allclose(r.force[0, :, 3], x * r.force[0, :, 2], atol=1e-9)
    assert np.max(np.abs(r.force[0, :, 2])) > 0
