"""The exact-discretisation solver against independent integrators and itself."""

import numpy as np
import pytest
from reference_model import first_order, random_vehicles
from scipy.integrate import solve_ivp

from halfcar import VehicleParams
from halfcar.roads.profiles import (
    CompositeRoad,
    FlatHump,
    ISO8608Road,
    ParabolicBump,
    Pothole,
    Ramp,
    RoundCushion,
    Sine,
    Step,
    wheel_inputs,
)
from halfcar.sim.solver import (
    DEFAULT_SPEED,
    _forcing,
    _run_blocked,
    _run_loop,
    discretize_foh,
    simulate,
    simulate_inputs,
)

TABLE3 = VehicleParams()


def reference_states(params, road, speed, t, x0, rtol=1e-12):
    """``solve_ivp`` (DOP853, rtol 1e-12) on the Lagrange-derived model with the exact road,
    restarted at every kink of the road under either tyre so no step straddles one."""
    A, B = first_order(params)
    L = float(params.lf + params.lr)

    def height(x, x_mid):
        # The road between two kinks, continued to the interval's ends: at a kink the
        # integrator must see the piece it is integrating, not the next one.
        if not hasattr(road, "pieces"):
            return road(x)
        breaks, coeffs = road.pieces()
        i = np.searchsorted(breaks, x_mid, side="right")
        y = x - np.concatenate([breaks[:1], breaks])[i]
        return sum(c * y**j for j, c in enumerate(coeffs[i]))

    def u(tt, mid=None):
        x = x0 + speed * tt
        xm = x if mid is None else x0 + speed * mid
        return np.array([height(x, xm), height(x - L, xm - L)])

    def rhs(tt, s, mid=None):
        return A @ s + B @ u(tt, mid)

    edges = [e for a, b in road.features for e in (a, b)]
    if hasattr(road, "pieces"):  # every break point, not just the features' ends
        edges = list(road.pieces()[0])
    kinks = [(e - x0 + d) / speed for e in edges for d in (0.0, L)]
    bounds = [t[0]] + sorted(k for k in kinks if t[0] < k < t[-1]) + [t[-1]]
    s0, out = np.zeros(8), np.empty((t.size, 8))
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        sol = solve_ivp(rhs, (a, b), s0, method="DOP853", rtol=rtol, atol=1e-15,
                        dense_output=True, args=(0.5 * (a + b),))
        inside = (t >= a) & (t <= b)
        out[inside] = sol.sol(t[inside]).T
        s0 = sol.y[:, -1]
    sdot = np.array([rhs(tt, s) for tt, s in zip(t, out, strict=True)])
    return out, sdot


def rel_err(a, b, axis=None):
    return np.max(np.abs(a - b), axis=axis) / np.max(np.abs(b), axis=axis)


@pytest.fixture(scope="module")
def bump_reference():
    r = simulate(TABLE3, ParabolicBump(), DEFAULT_SPEED)
    s, sdot = reference_states(TABLE3, ParabolicBump(), DEFAULT_SPEED, r.t, r.front_position[0])
    return r, s, sdot


def test_bump_is_exact_at_the_output_rate(bump_reference):
    # The default for a bump drive: the exact polynomial discretisation at 1 kHz, no
    # oversampling, every state within 1e-10 of its peak.
    r0, s_ref, sdot_ref = bump_reference
    assert np.all(rel_err(r0.states[0], s_ref, axis=0) <= 1e-10)  # every state
    assert rel_err(r0.heave_acceleration[0], sdot_ref[:, 6]) <= 1e-10
    assert rel_err(r0.pitch_acceleration[0], sdot_ref[:, 7]) <= 1e-10


def test_bump_first_order_hold_errors_as_documented(bump_reference):
    r0, s_ref, sdot_ref = bump_reference
    r = simulate(TABLE3, ParabolicBump(), DEFAULT_SPEED, oversample=32, method="foh")
    np.testing.assert_array_equal(r.t, r0.t)
    assert np.all(rel_err(r.states[0], s_ref, axis=0) <= 1e-6)  # every state
    assert rel_err(r.heave_acceleration[0], sdot_ref[:, 6]) <= 1e-6
    # At the plain 1 kHz grid the hold's error is what the solver's docstring states.
    r1 = simulate(TABLE3, ParabolicBump(), DEFAULT_SPEED, method="foh")
    assert 1e-6 < rel_err(r1.pitch[0], s_ref[:, 3]) < 3e-5
    assert rel_err(r1.heave_acceleration[0], sdot_ref[:, 6]) < 1e-3


def test_foh_matches_python_control_forced_response():
    # python-control's forced_response integrates an input that is linear between samples
    # exactly: an independent implementation of the same discretisation.
    import control

    A, B = first_order(TABLE3)
    r = simulate(TABLE3, ParabolicBump(), DEFAULT_SPEED, method="foh")
    sys = control.ss(A, B, np.eye(8), np.zeros((8, 2)))
    resp = control.forced_response(sys, T=r.t, U=r.u[0].T)
    assert rel_err(r.states[0], resp.states.T) < 1e-10


def _order(errors, hs):
    return np.polyfit(np.log(hs), np.log(errors), 1)[0]


def test_convergence_order_two_on_smooth_road():
    road = Sine(amplitude=0.01, wavelength=4.0, start=-50.0)  # smooth under both tyres
    speed, rate = 6.0, 100.0
    t = np.arange(301) / rate
    s_ref, _ = reference_states(TABLE3, road, speed, t, 0.0)
    oversamples = np.array([1, 2, 4, 8])
    errs = [rel_err(simulate(TABLE3, road, speed, duration=3.0, rate=rate, x0=0.0,
                             oversample=int(k)).states[0], s_ref) for k in oversamples]
    assert 1.9 <= _order(errs, 1 / oversamples) <= 2.1, errs


def test_convergence_order_two_on_bump(bump_reference):
    r0, s_ref, _ = bump_reference
    oversamples = np.array([1, 2, 4, 8, 16])
    errs = [rel_err(simulate(TABLE3, oversample=int(k), method="foh").states[0], s_ref)
            for k in oversamples]
    assert np.all(np.diff(errs) < 0)
    assert 1.8 <= _order(errs, 1 / oversamples) <= 2.2, errs


# -- batches and the fast path ------------------------------------------------------------
def test_batch_equals_loop_of_single_runs():
    vehicles = random_vehicles(7, 11)
    road = ParabolicBump(start=2.0)
    batch = simulate(vehicles, road, 2.0, duration=4.0)
    for i in range(7):
        single = simulate(vehicles.unbatch(i), road, 2.0, duration=4.0, x0=batch.front_position[0])
        np.testing.assert_allclose(batch.states[i], single.states[0], rtol=0,
                                   atol=1e-12 * np.abs(single.states[0]).max())
        np.testing.assert_array_equal(batch.u[i], single.u[0])


@pytest.mark.parametrize("n", [2, 3, 12, 13, 25, 1001])
def test_blocked_recursion_equals_plain_loop(n):
    vehicles = random_vehicles(5, n)
    A, B = _state_space(vehicles)
    Phi, G1, G2 = discretize_foh(A, B, 1e-3)
    rng = np.random.default_rng(n)
    s0 = rng.normal(0, 0.01, (5, 8))
    for u in (rng.normal(0, 0.01, (n, 2)), rng.normal(0, 0.01, (5, n, 2))):
        ref = _run_loop(Phi, _forcing(G1, G2, u), s0)
        for block in (1, 4, 12, 64):
            fast = _run_blocked(Phi, G1, G2, u, s0, block)
            assert fast.shape == ref.shape == (5, n, 8)
            assert rel_err(fast, ref) < 1e-10


def _state_space(vehicles):
    from halfcar.vehicle.model import state_space

    return state_space(vehicles)


def test_fast_path_equals_loop_for_varying_wheelbase_batch():
    vehicles = random_vehicles(9, 5)  # lf, lr differ: each vehicle has its own rear delay
    assert np.ptp(vehicles.wheelbase) > 0.5
    road = ParabolicBump(start=1.0)
    r = simulate(vehicles, road, 3.0, duration=3.0, method="foh")
    assert r.u.shape == (9, r.t.size, 2)
    ref = simulate_inputs(vehicles, r.t, r.u, method="loop")
    assert rel_err(r.states, ref) < 1e-10
    for i in range(9):  # each vehicle's rear tyre is its own wheelbase behind
        np.testing.assert_array_equal(
            r.u[i, :, 1], road(r.front_position - float(vehicles.wheelbase[i])))


def test_fast_path_equals_loop_for_doe_batch_shared_road():
    base = TABLE3
    f = np.array(np.meshgrid(*[[0.8, 1.0, 1.2]] * 4)).reshape(4, -1)
    doe = base.replace(kfs=base.kfs * f[0], krs=base.krs * f[1], bf=base.bf * f[2],
                       br=base.br * f[3])
    r = simulate(doe, ParabolicBump(start=0.5), DEFAULT_SPEED, duration=3.0, method="foh")
    assert r.states.shape == (81, 3001, 8)
    ref = simulate_inputs(doe, r.t, r.u[0], method="loop")
    assert rel_err(r.states, ref) < 1e-10


# -- wheelbase delay ------------------------------------------------------------------------
def test_rear_input_is_front_input_delayed_by_wheelbase_over_speed():
    road = ParabolicBump(start=3.0)
    p = TABLE3
    rate, speed = 1000.0, p.wheelbase / 0.5  # delay 0.5 s = 500 samples exactly
    r = simulate(p, road, speed, rate=rate, duration=2.0, x0=0.0)
    d = 500
    np.testing.assert_allclose(r.u[0, d:, 1], r.u[0, :-d, 0], rtol=0, atol=1e-15)
    assert np.all(r.u[0, :d, 1] == 0) and r.u[0, :, 0].max() > 0.039
    u = wheel_inputs(road, r.front_position, p.wheelbase)
    np.testing.assert_array_equal(u, r.u[0])


def test_response_to_delayed_rear_input_is_time_shifted():
    # Superposition + time invariance: the rear tyre's contribution to the response is the
    # response to the *undelayed* profile under the rear tyre, shifted by the delay.
    p = TABLE3
    rate, d = 1000.0, 500
    speed = p.wheelbase / (d / rate)
    t = np.arange(2501) / rate
    road = ParabolicBump(start=0.5)
    r = simulate(p, road, speed, rate=rate, duration=2.5, x0=0.0, method="foh")
    front = road(r.front_position)
    z = np.zeros_like(front)
    from_front = simulate_inputs(p, t, np.stack([front, z], axis=1))[0]
    from_rear_now = simulate_inputs(p, t, np.stack([z, front], axis=1))[0]
    shifted = np.vstack([np.zeros((d, 8)), from_rear_now[:-d]])
    assert rel_err(r.states[0], from_front + shifted) < 1e-12


# -- input checks ---------------------------------------------------------------------------
@pytest.mark.parametrize("t, u, match", [
    (np.array([0.0, 0.1, 0.3]), np.zeros((3, 2)), "uniform"),
    (np.array([0.0]), np.zeros((1, 2)), "at least two"),
    (np.arange(3) * 0.1, np.zeros((4, 2)), "shape"),
    (np.arange(3) * 0.1, np.array([[0, 0], [np.nan, 0], [0, 0]]), "NaN"),
])
def test_simulate_inputs_rejects_bad_input(t, u, match):
    with pytest.raises(ValueError, match=match):
        simulate_inputs(TABLE3, t, u)


def test_simulate_rejects_bad_settings():
    with pytest.raises(ValueError, match="method"):
        simulate_inputs(TABLE3, np.arange(3) * 0.1, np.zeros((3, 2)), method="rk4")
    with pytest.raises(ValueError, match="oversample"):
        simulate(TABLE3, oversample=0)
    with pytest.raises(ValueError, match="speed"):
        simulate(TABLE3, speed=-1.0)
    with pytest.raises(ValueError, match="rate"):
        simulate(TABLE3, rate=0.0)


def test_blas_threads_restored_after_solve():
    from threadpoolctl import threadpool_info

    before = [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]
    simulate(TABLE3, duration=0.5)
    with pytest.raises(ValueError):
        simulate_inputs(TABLE3, np.arange(3) * 0.1, np.array([[0, 0], [np.nan, 0], [0, 0]]))
    after = [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]
    assert after == before


# -- exact piecewise-polynomial roads ---------------------------------------------------------
@pytest.mark.parametrize("road", [
    FlatHump(height_m=0.075, ramp=0.6, plateau=1.0, start=1.0),
    Pothole(depth=0.03, width=0.5, start=1.0),
    Step(height_m=0.05, at=1.0),
    Step(height_m=-0.08, at=1.0),
    Ramp(height_m=0.1, length=0.3, start=1.0),
    RoundCushion(height_m=0.06, width=1.2, start=1.0),
    CompositeRoad((ParabolicBump(start=1.0), Pothole(start=1.9), Step(-0.03, at=3.1))),
], ids=lambda r: type(r).__name__)
def test_piecewise_polynomial_roads_are_exact(road):
    # Against solve_ivp on the independently derived model, restarted at every break under
    # either tyre: every state within 1e-10 of its peak at the plain output rate, with the
    # front and rear kinks falling inside steps (speed and rate not commensurate).
    speed = 3.7
    r = simulate(TABLE3, road, speed, duration=2.5, x0=0.0)
    s_ref, sdot_ref = reference_states(TABLE3, road, speed, r.t, 0.0, rtol=1e-13)
    assert np.all(rel_err(r.states[0], s_ref, axis=0) <= 1e-10), rel_err(r.states[0], s_ref, 0)
    assert rel_err(r.heave_acceleration[0], sdot_ref[:, 6]) <= 1e-10
    # The hold on the same grid is far off (the exact path is not the hold in disguise).
    foh = simulate(TABLE3, road, speed, duration=2.5, x0=0.0, method="foh")
    assert rel_err(foh.states[0], s_ref) > 1e-7


def test_exact_with_a_kink_on_a_sample_and_a_coarse_rate():
    # A step exactly on a sample time, at 50 Hz (the bump spans a few steps only).
    road = Step(height_m=0.05, at=1.0)
    r = simulate(TABLE3, road, 2.0, duration=2.0, rate=50.0, x0=0.0)
    s_ref, _ = reference_states(TABLE3, road, 2.0, r.t, 0.0)
    assert rel_err(r.states[0], s_ref) <= 1e-10
    b = ParabolicBump(start=1.0)
    r = simulate(TABLE3, b, 2.0, duration=2.0, rate=50.0, x0=0.0)
    s_ref, _ = reference_states(TABLE3, b, 2.0, r.t, 0.0)
    assert rel_err(r.states[0], s_ref) <= 1e-10


def test_exact_batch_with_varying_wheelbase_equals_single_runs():
    vehicles = random_vehicles(6, 5)
    assert np.ptp(vehicles.wheelbase) > 0.5
    road = CompositeRoad((ParabolicBump(start=1.0), Pothole(start=2.2)))
    batch = simulate(vehicles, road, 3.0, duration=3.0, x0=0.0)
    for i in range(6):
        single = simulate(vehicles.unbatch(i), road, 3.0, duration=3.0, x0=0.0)
        np.testing.assert_allclose(batch.states[i], single.states[0], rtol=0,
                                   atol=1e-12 * np.abs(single.states[0]).max())
        np.testing.assert_array_equal(
            batch.u[i, :, 1], road(batch.front_position - float(vehicles.wheelbase[i])))


def test_sampled_roads_keep_the_first_order_hold():
    road = ISO8608Road("C", seed=2)
    r = simulate(TABLE3, road, 10.0, duration=2.0, x0=0.0)
    ref = simulate_inputs(TABLE3, r.t, r.u[0], method="loop")
    assert rel_err(r.states[0], ref) < 1e-12
    with pytest.raises(ValueError, match="piecewise-polynomial"):
        simulate(TABLE3, road, 10.0, duration=1.0, method="exact")
    with pytest.raises(ValueError, match="method"):
        simulate(TABLE3, method="rk4")


def test_oversampled_run_keeps_only_output_samples():
    # 81 vehicles, oversample 32: the fine grid is folded into the output step, never held.
    import tracemalloc

    f = np.array(np.meshgrid(*[[0.8, 1.0, 1.2]] * 4)).reshape(4, -1)
    doe = TABLE3.replace(kfs=TABLE3.kfs * f[0], krs=TABLE3.krs * f[1], bf=TABLE3.bf * f[2],
                         br=TABLE3.br * f[3])
    road = ISO8608Road("C", seed=1, n_waves=50)
    tracemalloc.start()
    r = simulate(doe, road, 8.0, duration=2.0, x0=0.0, oversample=32)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    out = r.states.nbytes
    assert r.states.shape == (81, 2001, 8)
    root = r.states
    while root.base is not None:
        root = root.base
    assert root.nbytes <= 1.02 * out  # no fine trajectory kept alive behind the result
    assert peak < 8 * out  # the fine trajectory alone would be 32x the output
    # ... and it is the fine hold: one vehicle against the hold run on the fine grid.
    tf = np.arange(2000 * 32 + 1) / 32000
    u = wheel_inputs(road, 8.0 * tf, float(np.max(doe.wheelbase)))
    fine = simulate_inputs(doe.unbatch(40), tf, u, method="loop")[0, ::32]
    assert rel_err(r.states[40], fine) < 1e-11


def test_simulate_road_with_one_track_per_vehicle_equals_separate_runs():
    # The entry for tools that place the tyres themselves (a speed scan, aligned fits).
    from halfcar.sim.solver import simulate_road, time_grid

    road = CompositeRoad((ParabolicBump(start=2.0), Step(0.02, at=3.0)))
    speeds = np.array([1.1, 2.3, 4.0])
    t = time_grid(3.0, 500.0)
    xf = np.stack([0.5 + v * t for v in speeds])
    batch = VehicleParams.stack([TABLE3] * 3)
    states, u = simulate_road(batch, road, t, xf)
    for i, v in enumerate(speeds):
        one = simulate(TABLE3, road, float(v), duration=3.0, rate=500.0, x0=0.5)
        np.testing.assert_allclose(states[i], one.states[0], rtol=0,
                                   atol=1e-12 * np.abs(one.states[0]).max())
        np.testing.assert_array_equal(u[i], one.u[0])
    with pytest.raises(ValueError, match="constant speed"):
        simulate_road(TABLE3, road, t, 0.5 + t**2)
    with pytest.raises(ValueError, match="front_position"):
        simulate_road(TABLE3, road, t, np.zeros(5))


def test_cached_operators_give_the_same_bits_and_stay_read_only():
    """The exact path keeps a vehicle's operators (state space, exponential, kink series):
    a repeat is the same computation's bits, a changed parameter is a new entry, and no
    caller can alter what the next one is handed."""
    from halfcar.sim import solver as S

    S._EXACT_OPERATORS.clear()
    rng = np.random.default_rng(7)
    p = VehicleParams().replace(kfs=float(rng.uniform(7e4, 1.3e5)),
                                br=float(rng.uniform(4e3, 7e3)))
    road = ParabolicBump(start=0.5)
    t = S.time_grid(2.0, 1000.0)
    xf = 0.3 + 1.1 * t
    A, B = S.state_space(p)
    wb = np.broadcast_to(np.asarray(p.wheelbase, dtype=float), (1,))
    with S._single_threaded_blas():  # as simulate_road runs it (BLAS threads move bits)
        fresh, _ = S._simulate_exact(A, B, road, xf, wb, t[1] - t[0])  # no cache involved
    first, _ = S.simulate_road(p, road, t, xf)
    again, _ = S.simulate_road(p, road, t, xf)
    assert np.array_equal(first, fresh) and np.array_equal(again, fresh)
    A2, _, (Phi, *_), _ = S._EXACT_OPERATORS.get(p, t[1] - t[0], road.degree)
    assert not Phi.flags.writeable and not A2.flags.writeable
    other, _ = S.simulate_road(p.replace(kfs=p.kfs * 1.01), road, t, xf)
    assert np.max(np.abs(other - first)) > 1e-6 * np.max(np.abs(first))
