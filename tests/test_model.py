"""The model core against independent physics: energies, eigen-solves, closed forms."""

import math

import numpy as np
import pytest
import scipy.linalg
import scipy.optimize
import scipy.signal
from reference_model import (
    first_order,
    lagrange_matrices,
    random_vehicles,
    total_energy,
)

from halfcar import VehicleParams
from halfcar.sim.solver import simulate_inputs
from halfcar.vehicle.model import modes, printed_form_matrices, state_space
from halfcar.vehicle.params import GRAVITY, second_order, static_sag

TABLE3 = VehicleParams()


# -- matrices ---------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1])
def test_state_space_equals_lagrange_derivation(seed):
    vehicles = random_vehicles(5, seed)
    A, B = state_space(vehicles)
    for i in range(5):
        A_ref, B_ref = first_order(vehicles.unbatch(i))
        np.testing.assert_allclose(A[i], A_ref, rtol=1e-12, atol=1e-12 * np.abs(A_ref).max())
        np.testing.assert_allclose(B[i], B_ref, rtol=1e-12, atol=1e-12 * np.abs(B_ref).max())


def test_second_order_matrices_are_symmetric_and_positive_definite():
    sys = second_order(random_vehicles(20, 2))
    for X in (sys.K, sys.C):
        np.testing.assert_allclose(X, np.swapaxes(X, 1, 2), rtol=0, atol=0)
    assert np.all(np.linalg.eigvalsh(sys.K) > 0)
    assert np.all(np.linalg.eigvalsh(sys.C) >= -1e-9 * np.abs(sys.C).max())


# -- modes ------------------------------------------------------------------------------
def test_table3_undamped_frequencies_match_issue_and_generalised_eigensolve():
    M, _, K, _ = lagrange_matrices(TABLE3)
    ref = np.sqrt(scipy.linalg.eigh(K, M, eigvals_only=True)) / (2 * np.pi)
    got = modes(TABLE3).undamped_hz[0]
    np.testing.assert_allclose(got, ref, rtol=1e-10)
    # The issue's figures, to their printed precision.
    assert np.all(np.abs(got - [1.454, 2.061, 16.70, 17.46]) <= [5e-4, 5e-4, 5e-3, 5e-3]), got


def _roots_from_modes(wn, zeta):
    """The 8 eigenvalues a set of (wn, zeta) modes stands for."""
    roots = []
    for w, z in zip(wn, zeta, strict=True):
        s = np.sqrt(complex(z * z - 1.0))  # imaginary for underdamped modes
        roots += [-z * w + w * s, -z * w - w * s]
    return np.array(roots)


def _independent_roots(params):
    """Eigenvalues of the generalised first-order problem built from the energies."""
    M, C, K, _ = lagrange_matrices(params)
    Z, Id = np.zeros((4, 4)), np.eye(4)
    return scipy.linalg.eig(np.block([[Z, Id], [-K, -C]]), np.block([[Id, Z], [Z, M]]),
                            right=False)


def _same_roots(a, b, rtol):
    """The two sets of complex numbers agree (best one-to-one matching)."""
    rows, cols = scipy.optimize.linear_sum_assignment(np.abs(a[:, None] - b[None, :]))
    assert len(rows) == len(a) == len(b)
    assert np.max(np.abs(a[rows] - b[cols])) <= rtol * np.max(np.abs(b)), (a, b)


@pytest.mark.parametrize("params", [
    TABLE3,
    TABLE3.replace(bf=80_000.0, br=50_000.0),  # two overdamped modes
    TABLE3.replace(bf=0.0, br=0.0),  # undamped: zeta = 0, damped = undamped
    # One overdamped mode whose real roots straddle an underdamped pair in modulus.
    VehicleParams(m1=167.0, m2=83.5, m3=2041.0, I3=5623.0, kfs=295500.0, krs=73340.0,
                  kft=743800.0, krt=1071000.0, bf=190000.0, br=2950.0, lf=0.961, lr=1.0),
], ids=["table3", "overdamped", "undamped", "straddling"])
def test_modes_reproduce_independent_eigenvalues(params):
    m = modes(params)
    wn, zeta, wd = 2 * np.pi * m.natural_hz[0], m.damping_ratio[0], 2 * np.pi * m.damped_hz[0]
    lam = _independent_roots(params)
    # The four (wn, zeta) stand for exactly the eight eigenvalues, none left out.
    _same_roots(_roots_from_modes(wn, zeta), lam, 1e-9)
    under = zeta < 1
    np.testing.assert_allclose(wd[under], wn[under] * np.sqrt(1 - zeta[under] ** 2), rtol=1e-9)
    assert np.all(wd[~under] == 0)
    assert (~under).sum() == np.sum(lam.imag == 0) // 2
    assert np.all(np.diff(wn) >= 0)


def test_table3_damping_ratios_pair_with_their_frequencies():
    # Each ratio must belong to the frequency it is listed with: zeta wn is the decay rate
    # of the same eigenvalue whose imaginary part is the damped frequency.
    m = modes(TABLE3)
    lam = _independent_roots(TABLE3)
    up = lam[lam.imag > 0]
    for wd, z in zip(2 * np.pi * m.damped_hz[0], m.damping_ratio[0], strict=True):
        match = up[np.argmin(np.abs(up.imag - wd))]
        assert math.isclose(z, -match.real / abs(match), rel_tol=1e-9)
    # Body modes ~0.2 damping, wheel hop ~0.24 (5000 N s/m on 100 kg over ~1.1e6 N/m).
    wheel_zeta = 5000.0 / (2 * math.sqrt((1e6 + 1e5) * 100.0))
    assert 0.1 < m.damping_ratio[0, 0] < 0.3
    assert abs(m.damping_ratio[0, 2] - wheel_zeta) < 0.03


def test_modes_batch_equals_singles():
    vehicles = random_vehicles(6, 3).replace(bf=np.array([300, 1e3, 5e3, 2e4, 6e4, 1e5]))
    mb = modes(vehicles)
    for i in range(6):
        ms = modes(vehicles.unbatch(i))
        np.testing.assert_allclose(mb.undamped_hz[i], ms.undamped_hz[0], rtol=1e-12)
        np.testing.assert_allclose(mb.damping_ratio[i], ms.damping_ratio[0], rtol=1e-12)
        np.testing.assert_allclose(mb.natural_hz[i], ms.natural_hz[0], rtol=1e-12)
        np.testing.assert_allclose(mb.damped_hz[i], ms.damped_hz[0], rtol=1e-12)


def test_mode_shapes_are_mass_normalised_eigenvectors():
    m = modes(TABLE3)
    M, _, K, _ = lagrange_matrices(TABLE3)
    V = m.shapes[0]
    np.testing.assert_allclose(V.T @ M @ V, np.eye(4), atol=1e-10)
    np.testing.assert_allclose(V.T @ K @ V, np.diag((2 * np.pi * m.undamped_hz[0]) ** 2),
                               rtol=1e-9, atol=1e-6)


# -- static sag -------------------------------------------------------------------------
def test_table3_static_sag_closed_form():
    p = TABLE3
    L = p.lf + p.lr
    spring_f, spring_r = p.m3 * GRAVITY * p.lr / L, p.m3 * GRAVITY * p.lf / L  # lever rule
    tyre_f, tyre_r = spring_f + p.m1 * GRAVITY, spring_r + p.m2 * GRAVITY
    drop_f = spring_f / p.kfs + tyre_f / p.kft  # how far the body's front point sinks
    drop_r = spring_r / p.krs + tyre_r / p.krt
    sag = static_sag(p)
    assert math.isclose(sag.front_suspension, spring_f / p.kfs, rel_tol=1e-12)
    assert math.isclose(sag.rear_suspension, spring_r / p.krs, rel_tol=1e-12)
    assert math.isclose(sag.front_tyre, tyre_f / p.kft, rel_tol=1e-12)
    assert math.isclose(sag.rear_tyre, tyre_r / p.krt, rel_tol=1e-12)
    assert math.isclose(sag.pitch, (drop_r - drop_f) / L, rel_tol=1e-12)  # + nose-up
    assert math.isclose(sag.x3, -(drop_f * p.lr + drop_r * p.lf) / L, rel_tol=1e-12)
    # The issue's figures.
    assert abs(1e3 * sag.front_suspension - 85.8) < 0.05
    assert abs(1e3 * sag.rear_suspension - 42.9) < 0.05
    assert abs(math.degrees(sag.pitch) + 0.863) < 5e-4  # nose-down
    assert sag.describe().count("85.8") == 1


@pytest.mark.parametrize("seed", range(3))
def test_static_sag_is_force_equilibrium_for_random_vehicles(seed):
    p = random_vehicles(1, seed).unbatch(0)
    sag = static_sag(p)
    # Moment balance about the front tyre contact and vertical force balance.
    L = p.lf + p.lr
    w = GRAVITY * (p.m1 + p.m2 + p.m3)
    tyre_f, tyre_r = p.kft * sag.front_tyre, p.krt * sag.rear_tyre
    assert math.isclose(tyre_f + tyre_r, w, rel_tol=1e-12)
    assert math.isclose(tyre_r * L, GRAVITY * (p.m3 * p.lf + p.m2 * L), rel_tol=1e-12)
    assert math.isclose(p.kfs * sag.front_suspension * p.lf,
                        p.krs * sag.rear_suspension * p.lr, rel_tol=1e-10)


def test_static_sag_rejects_batches():
    with pytest.raises(ValueError, match="single vehicle"):
        static_sag(random_vehicles(2, 0))


# -- printed vs corrected equations -----------------------------------------------------
def test_printed_equations_unstable_corrected_stable_table3():
    A_pr, _ = printed_form_matrices(TABLE3)
    A_ok, _ = state_space(TABLE3)
    assert np.linalg.eigvals(A_pr[0]).real.max() > 1.0  # grows faster than e^t
    assert np.linalg.eigvals(A_ok[0]).real.max() < -1.0


def test_printed_equations_unstable_for_random_vehicles_corrected_stable():
    vehicles = random_vehicles(200, 7)
    growth_printed = np.linalg.eigvals(printed_form_matrices(vehicles)[0]).real.max(axis=1)
    growth_ok = np.linalg.eigvals(state_space(vehicles)[0]).real.max(axis=1)
    assert np.all(growth_printed > 0)
    assert np.all(growth_ok < 0)
    # Without damping the corrected model is marginally stable (energy conserved), the
    # printed one still diverges.
    undamped = vehicles.replace(bf=np.zeros(200), br=np.zeros(200))
    lam = np.linalg.eigvals(state_space(undamped)[0])
    assert np.abs(lam.real).max() < 1e-8 * np.abs(lam).max()
    assert np.all(np.linalg.eigvals(printed_form_matrices(undamped)[0]).real.max(axis=1) > 0)


# -- energy -----------------------------------------------------------------------------
def _kick():
    return np.array([0.01, -0.02, 0.03, 0.02, 0.5, -0.3, 0.2, -0.1])


def test_energy_conserved_without_damping():
    p = TABLE3.replace(bf=0.0, br=0.0)
    t = np.arange(3001) * 1e-3
    s = simulate_inputs(p, t, np.zeros((t.size, 2)), s0=_kick())[0]
    E = total_energy(p, s)
    assert np.ptp(E) <= 1e-10 * E[0]
    # ... and it does move: most energy changes hands between kinetic and elastic.
    kinetic = total_energy(p, np.hstack([np.zeros((t.size, 4)), s[:, 4:]]))
    assert np.ptp(kinetic) > 0.5 * E[0]


def test_energy_lost_equals_damper_dissipation():
    p = TABLE3
    h = 1e-4
    t = np.arange(10001) * h
    s = simulate_inputs(p, t, np.zeros((t.size, 2)), s0=_kick())[0]
    E = total_energy(p, s)
    vf = s[:, 6] + p.lf * s[:, 7] - s[:, 4]  # damper velocities
    vr = s[:, 6] - p.lr * s[:, 7] - s[:, 5]
    dissipated = scipy.integrate.simpson(p.bf * vf**2 + p.br * vr**2, x=t)
    assert math.isclose(E[0] - E[-1], dissipated, rel_tol=1e-7)
    assert np.all(np.diff(E) <= 1e-12 * E[0])


# -- limiting cases ---------------------------------------------------------------------
def _symmetric(**kw):
    base = dict(m1=80.0, m2=80.0, lf=1.4, lr=1.4, kfs=1.5e5, krs=1.5e5, bf=4e3, br=4e3,
                kft=9e5, krt=9e5)
    base.update(kw)
    return TABLE3.replace(**base)


def _oscillator_step(t, wn, zeta):
    """Unit step response of ``(2 zeta wn s + wn^2) / (s^2 + 2 zeta wn s + wn^2)``:
    a mass on a spring and damper whose base steps by 1."""
    sigma, wd = zeta * wn, wn * math.sqrt(1 - zeta**2)
    tt = np.clip(t, 0, None)
    y = 1 - np.exp(-sigma * tt) * (np.cos(wd * tt) - sigma / wd * np.sin(wd * tt))
    return np.where(t >= 0, y, 0.0)


def _ramp_step_response(t, t0, h, wn, zeta):
    """Response to a base rising linearly from 0 at ``t0 - h`` to 1 at ``t0`` (the sampled
    step as the first-order hold sees it): the step response averaged over the ramp."""
    tau = np.linspace(0, h, 2001)
    y = _oscillator_step(t[:, None] - (t0 - h) - tau[None, :], wn, zeta)
    return scipy.integrate.simpson(y, x=tau, axis=1) / h


def _rigid_tyre_error(mode, kt):
    p = _symmetric(kft=kt, krt=kt)
    h, H, t0 = 1e-3, 0.05, 0.2
    t = np.arange(2001) * h
    step = np.where(t >= t0 - 1e-12, H, 0.0)
    sign = 1.0 if mode == "heave" else -1.0
    s = simulate_inputs(p, t, np.stack([step, sign * step], axis=1))[0]
    k, b, l = p.kfs, p.bf, p.lf
    if mode == "heave":  # m3 x3'' + 2b x3' + 2k x3 = 2b u' + 2k u
        wn, zeta, scale, idx, other = math.sqrt(2 * k / p.m3), b / math.sqrt(2 * k * p.m3), H, 2, 3
    else:  # I3 phi'' + 2b l^2 phi' + 2k l^2 phi = 2l (b u' + k u), u front = -u rear
        wn = math.sqrt(2 * k * l**2 / p.I3)
        zeta = b * l**2 / math.sqrt(2 * k * l**2 * p.I3)
        scale, idx, other = H / l, 3, 2
    ref = scale * _ramp_step_response(t, t0, h, wn, zeta)
    assert np.max(np.abs(s[:, other])) < 1e-9 * np.max(np.abs(s[:, idx]))
    return np.max(np.abs(s[:, idx] - ref)) / np.max(np.abs(ref)), k / kt


@pytest.mark.parametrize("mode", ["heave", "pitch"])
def test_rigid_tyres_symmetric_axles_reduce_to_single_mass_oscillator(mode):
    # As the tyres stiffen, the body converges to the closed-form 1-DOF oscillator whose
    # base is the road, with an error of the order of the tyres' compliance k/kt.
    err_soft, ratio_soft = _rigid_tyre_error(mode, 1e10)
    err_stiff, ratio_stiff = _rigid_tyre_error(mode, 1e12)
    assert err_soft < 3 * ratio_soft
    assert err_stiff < 3 * ratio_stiff
    assert err_stiff < err_soft / 30


@pytest.mark.parametrize("input_kind", ["bump", "random"])
def test_symmetric_vehicle_does_not_pitch_under_equal_heave_input(input_kind):
    p = _symmetric(I3=3000.0)
    t = np.arange(3001) * 1e-3
    if input_kind == "bump":
        xi = np.clip((t - 0.5) / 0.3, 0, 1)
        u = 0.04 * 4 * xi * (1 - xi)
    else:
        u = np.cumsum(np.random.default_rng(0).normal(0, 1e-4, t.size))
    s = simulate_inputs(p, t, np.stack([u, u], axis=1))[0]
    assert np.max(np.abs(s[:, 2])) > 1e-3
    assert np.max(np.abs(s[:, 3])) * p.lf < 1e-12 * np.max(np.abs(s[:, 2]))
    np.testing.assert_allclose(s[:, 0], s[:, 1], rtol=0, atol=1e-12 * np.abs(s[:, 0]).max())


def test_symmetric_vehicle_heave_equals_quarter_car():
    # Equal input on a symmetric vehicle: each axle carries half the body, a quarter car
    # (here a "half" car of one axle), simulated independently with scipy.signal.lsim.
    p = _symmetric()
    ms, mu, k, b, kt = p.m3 / 2, p.m1, p.kfs, p.bf, p.kft
    A = np.array([[0, 0, 1, 0], [0, 0, 0, 1],
                  [-(k + kt) / mu, k / mu, -b / mu, b / mu],
                  [k / ms, -k / ms, b / ms, -b / ms]])
    B = np.array([[0], [0], [kt / mu], [0]])
    t = np.arange(2001) * 1e-3
    u = 0.03 * np.sin(2 * np.pi * 1.7 * t) * (t > 0.1) * np.sin(np.pi * np.clip(t - 0.1, 0, 1))
    _, _, x = scipy.signal.lsim((A, B, np.eye(4), np.zeros((4, 1))), u, t)
    s = simulate_inputs(p, t, np.stack([u, u], axis=1))[0]
    for ours, ref in ((s[:, 0], x[:, 0]), (s[:, 2], x[:, 1]), (s[:, 6], x[:, 3])):
        assert np.max(np.abs(ours - ref)) < 1e-9 * np.max(np.abs(ref))


# -- derived outputs --------------------------------------------------------------------
def test_static_block_under_front_tyre_is_a_rigid_rotation():
    # Parked with the front tyre on a block of height a: the linear model tilts rigidly,
    # the load distribution (so spring travel and tyre force) is unchanged.
    p, a = TABLE3, 0.1
    L = p.lf + p.lr
    t = np.arange(2) * 0.01
    sys = second_order(p)
    q = np.linalg.solve(sys.K[0], sys.Kt[0] @ [a, 0.0])
    np.testing.assert_allclose(q, [a, 0.0, a * p.lr / L, a / L], atol=1e-15)
    from halfcar.sim.response import Response

    r = Response(t, np.tile(np.r_[q, np.zeros(4)], (1, 2, 1)), np.tile([a, 0.0], (1, 2, 1)), p)
    np.testing.assert_allclose(r.travel, 0.0, atol=1e-15)
    np.testing.assert_allclose(r.tyre_force, 0.0, atol=1e-9)
    np.testing.assert_allclose(r.heave_acceleration, 0.0, atol=1e-9)


def test_output_signs_when_the_front_tyre_meets_the_bump():
    from halfcar.roads.profiles import ParabolicBump
    from halfcar.sim.solver import simulate

    r = simulate(TABLE3, ParabolicBump())
    hit = np.argmax(r.u[0, :, 0] > 0.02)  # front tyre half-way up the bump
    assert r.tyre_force[0, hit, 0] > 0  # + extra compression
    assert r.travel[0, hit, 0] < 0  # + extended: the suspension is compressed
    assert r.pitch[0, hit] > 0  # nose up
    np.testing.assert_allclose(r.tyre_force[0, :, 1], TABLE3.krt * (r.u[0, :, 1] - r.x2[0]))
    x = 0.7
    np.testing.assert_allclose(r.acceleration_at(x), r.heave_acceleration
                               + x * r.pitch_acceleration)
    s = r.summary()
    assert s["peak_pitch"][0] == np.abs(r.pitch).max()
    assert s["rms_acceleration"][0] == pytest.approx(np.sqrt(np.mean(r.heave_acceleration**2)))
    sag = static_sag(TABLE3)
    np.testing.assert_allclose(r.static_tyre_load()[0], [TABLE3.kft * sag.front_tyre,
                                                         TABLE3.krt * sag.rear_tyre], rtol=1e-12)
