"""An independent reference for the nonlinear model: scipy's solve_ivp on the effects' hooks.

The integrator under test holds the road and the forces piecewise linear on the
output grid and evaluates state-dependent forces every force step; this
reference tabulates the road (and state-independent forces) 20x finer and
evaluates the state-dependent forces at the adaptive solver's own times, so it
shares only the effects' physics.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from halfcar.effects import Context
from halfcar.vehicle.params import second_order


def reference_states(response, rtol=1e-10, atol=1e-12):
    """Integrate the model of ``response`` (an EffectResponse, batch 1) with solve_ivp."""
    params, road, effects = response.params, response.road, response.effects
    dyn = [e for e in effects if not e.measurement_only]
    p = {k: v[:, None] for k, v in params.arrays(1).items()}
    from halfcar.sim.effects_sim import reference_position

    ctxs = [Context(p=p, v=e.bind(1), batch=1, speed=response.speed,
                    ref=reference_position(road), x0=float(response.tyre_position[0, 0, 0]))
            for e in dyn]
    sys = second_order(params)
    C, K = sys.C[0].copy(), sys.K[0].copy()
    for e, c in zip(dyn, ctxs, strict=True):
        lt = e.linear_terms(c)
        if lt is not None:
            C = C + (0 if lt[0] is None else lt[0][0])
            K = K + (0 if lt[1] is None else lt[1][0])
    Minv = np.linalg.inv(sys.M[0])
    Kt = sys.Kt[0]
    L = float(p["lf"][0, 0] + p["lr"][0, 0])
    x0 = float(response.tyre_position[0, 0, 0])
    speed = response.speed
    profile = next((e for e in dyn if e.overrides("front_position")), None)
    env = next((e for e in dyn if e.overrides("road_height")), None)

    def tyre_positions(tt):
        tt = np.atleast_1d(tt)
        if profile is None:
            xf = x0 + speed * tt[None, :]
        else:
            c = ctxs[dyn.index(profile)]
            xf = profile.front_position(c, tt, x0, speed)
        return np.stack([xf, xf - L], axis=-1)  # (1, n, 2)

    def road_at(tt):
        x = tyre_positions(tt)
        if env is None:
            return road(x)
        return env.road_height(ctxs[dyn.index(env)], road, x)

    # Road, road rate and state-independent forces on a grid 20x finer than the response's,
    # interpolated linearly: far finer than the first-order hold under test.
    t = response.t
    fine = np.linspace(t[0], t[-1], 20 * (t.size - 1) + 1)
    u_f = road_at(fine)  # (1, n, 2)
    udot_f = np.gradient(u_f, fine, axis=1)
    ext_f = np.zeros((fine.size, 4))
    for e, c in zip(dyn, ctxs, strict=True):
        part = e.external_force(c, fine, u_f, udot_f)
        if part is not None:
            ext_f = ext_f + part[0]
    table = np.concatenate([u_f[0], udot_f[0], ext_f], axis=1)  # (n, 8)
    nonlinear = [(e, c) for e, c in zip(dyn, ctxs, strict=True) if e.overrides("force")]

    def rhs(tt, s):
        i = min(max(int((tt - fine[0]) / (fine[1] - fine[0])), 0), fine.size - 2)
        w = (tt - fine[i]) / (fine[1] - fine[0])
        row = table[i] * (1 - w) + table[i + 1] * w
        u, udot = row[None, None, :2], row[None, None, 2:4]
        q, qd = s[None, None, :4], s[None, None, 4:]
        f = Kt @ row[:2] + row[4:]
        ta = np.array([tt])
        for e, c in nonlinear:
            f = f + e.force(c, ta, q, qd, u, udot)[0, 0]
        qdd = Minv @ (f - C @ s[4:] - K @ s[:4])
        return np.concatenate([s[4:], qdd])

    sol = solve_ivp(rhs, (t[0], t[-1]), np.zeros(8), method="DOP853", t_eval=t, rtol=rtol,
                    atol=atol, max_step=0.002)
    assert sol.success, sol.message
    return sol.y.T
