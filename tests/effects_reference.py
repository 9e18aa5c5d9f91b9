"""An independent reference for the nonlinear model: scipy's solve_ivp on the effects' hooks.

The integrator under test holds the road and the forces piecewise linear on a
grid; this reference evaluates the road, its rate and every force at the
solver's own (adaptive) times, so it shares only the effects' physics.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from halfcar.effects import Context
from halfcar.model import second_order


def reference_states(response, rtol=1e-10, atol=1e-12):
    """Integrate the model of ``response`` (an EffectResponse, batch 1) with solve_ivp."""
    params, road, effects = response.params, response.road, response.effects
    dyn = [e for e in effects if not e.measurement_only]
    p = {k: v[:, None] for k, v in params.arrays(1).items()}
    ctxs = [Context(p=p, v=e.bind(1), batch=1, speed=response.speed) for e in dyn]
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

    eps = 1e-6

    def rhs(tt, s):
        ta = np.array([tt])
        u = road_at(ta)
        udot = (road_at(ta + eps) - road_at(ta - eps)) / (2 * eps)
        q, qd = s[None, None, :4], s[None, None, 4:]
        f = Kt @ u[0, 0]
        for e, c in zip(dyn, ctxs, strict=True):
            for part in (e.external_force(c, ta, u, udot), e.force(c, ta, q, qd, u, udot)):
                if part is not None:
                    f = f + part[0, 0]
        qdd = Minv @ (f - C @ s[4:] - K @ s[:4])
        return np.concatenate([s[4:], qdd])

    t = response.t
    sol = solve_ivp(rhs, (t[0], t[-1]), np.zeros(8), method="DOP853", t_eval=t, rtol=rtol,
                    atol=atol, max_step=0.002)
    assert sol.success, sol.message
    return sol.y.T
