"""An independent statement of the half-car's physics, for the tests only.

Nothing here imports :mod:`halfcar.vehicle.model`: the matrices are derived from the
energies of the elements (Lagrange's equations), not from the force balance the
package codes, so a sign or lever-arm slip in either shows up as a mismatch.

Coordinates as in the package: ``q = [x1, x2, x3, phi]``, phi + nose-up, so the
body's front attachment point is at ``x3 + lf*phi`` and the rear one at ``x3 - lr*phi``.
"""

import numpy as np


def _p(params, name):
    return float(np.asarray(getattr(params, name)))


def spring_stretches(params, q, u=(0.0, 0.0)):
    """Deflection of each spring: front/rear suspension, front/rear tyre (m)."""
    x1, x2, x3, phi = q
    lf, lr = _p(params, "lf"), _p(params, "lr")
    return np.array([
        (x3 + lf * phi) - x1,  # front suspension: body point above the front axle
        (x3 - lr * phi) - x2,  # rear suspension
        x1 - u[0],  # front tyre: axle above the road
        x2 - u[1],
    ])


def potential_energy(params, q, u=(0.0, 0.0)):
    k = np.array([_p(params, n) for n in ("kfs", "krs", "kft", "krt")])
    return 0.5 * np.sum(k * spring_stretches(params, q, u) ** 2)


def kinetic_energy(params, qd):
    m = np.array([_p(params, n) for n in ("m1", "m2", "m3", "I3")])
    return 0.5 * np.sum(m * np.asarray(qd) ** 2)


def dissipation(params, qd):
    """Rayleigh dissipation function: half the power the dampers absorb."""
    b = np.array([_p(params, "bf"), _p(params, "br")])
    return 0.5 * np.sum(b * spring_stretches(params, qd)[:2] ** 2)


def _hessian(f, n):
    """Hessian of a quadratic form by second differences (exact up to rounding)."""
    e = np.eye(n)
    f0 = f(np.zeros(n))
    return np.array([[f(e[i] + e[j]) - f(e[i]) - f(e[j]) + f0 for j in range(n)]
                     for i in range(n)])


def lagrange_matrices(params):
    """``M, C, K, Kt`` with ``M q'' + C q' + K q = Kt u`` from the energies."""
    M = _hessian(lambda qd: kinetic_energy(params, qd), 4)
    C = _hessian(lambda qd: dissipation(params, qd), 4)
    K = _hessian(lambda q: potential_energy(params, q), 4)
    # The generalised force of the road: -dV/dq at q = 0, per unit of each u.
    Kt = np.zeros((4, 2))
    for j in range(2):
        uj = np.eye(2)[j]
        Kt[:, j] = [-(potential_energy(params, np.eye(4)[i], uj) - potential_energy(
            params, np.zeros(4), uj) - potential_energy(params, np.eye(4)[i])) for i in range(4)]
    return M, C, K, Kt


def first_order(params):
    """``A, B`` of ``s' = A s + B u`` for ``s = [q, q']``, built from :func:`lagrange_matrices`."""
    M, C, K, Kt = lagrange_matrices(params)
    Minv = np.linalg.inv(M)
    A = np.block([[np.zeros((4, 4)), np.eye(4)], [-Minv @ K, -Minv @ C]])
    B = np.vstack([np.zeros((4, 2)), Minv @ Kt])
    return A, B


def total_energy(params, states, u=None):
    """Kinetic + elastic energy of each state row (J); ``u`` (N, 2) road heights or zero."""
    states = np.atleast_2d(states)
    u = np.zeros((states.shape[0], 2)) if u is None else u
    return np.array([kinetic_energy(params, s[4:]) + potential_energy(params, s[:4], uk)
                     for s, uk in zip(states, u, strict=True)])


def random_vehicles(n, seed):
    """``n`` random but physical vehicles (tyres stiffer than springs, as on real cars)."""
    from halfcar import VehicleParams

    rng = np.random.default_rng(seed)
    draw = {
        "m1": (30, 200), "m2": (30, 200), "m3": (500, 3000), "I3": (500, 8000),
        "kfs": (1e4, 3e5), "krs": (1e4, 3e5), "kft": (4e5, 3e6), "krt": (4e5, 3e6),
        "bf": (300, 1e4), "br": (300, 1e4), "lf": (0.8, 2.0), "lr": (0.8, 2.0),
    }
    return VehicleParams(**{k: rng.uniform(lo, hi, n) for k, (lo, hi) in draw.items()})
