"""Each effect's physics in isolation, against closed forms and independent computations."""

import numpy as np
import pytest
import scipy.linalg
from scipy.integrate import cumulative_trapezoid, quad
from scipy.signal import find_peaks

from halfcar import GRAVITY, ParabolicBump, Step, VehicleParams, simulate
from halfcar.effects import get_effect
from halfcar.effects.library import patch_average
from halfcar.roads.profiles import Road
from halfcar.sim.effects_sim import observe, simulate_effects
from halfcar.vehicle.params import second_order

FLAT = Step(height_m=0.0, at=1e6)


def _matrices(p: VehicleParams):
    s = second_order(p)
    return s.M[0], s.C[0], s.K[0]


def _energy(resp, K):
    """Kinetic + linear-spring energy about equilibrium (gravity is in the equilibrium)."""
    M, _, _ = _matrices(resp.params)
    q, qd = resp.states[0, :, :4], resp.states[0, :, 4:]
    return 0.5 * np.einsum("ni,ij,nj->n", qd, M, qd) + 0.5 * np.einsum("ni,ij,nj->n", q, K, q)


def _compression(resp):
    p = resp.params
    q = resp.states[0]
    d = np.stack([q[:, 0] - q[:, 2] - p.lf * q[:, 3], q[:, 1] - q[:, 2] + p.lr * q[:, 3]], -1)
    v = np.stack([q[:, 4] - q[:, 6] - p.lf * q[:, 7], q[:, 5] - q[:, 6] + p.lr * q[:, 7]], -1)
    return d, v


def _released_body(p, heave=-0.03, pitch=0.01):
    s0 = np.zeros(8)
    s0[2], s0[3] = heave, pitch
    return s0


# -- tire_damping ---------------------------------------------------------------------------
def test_tire_damping_gives_the_wheel_hop_the_damping_of_the_eigen_solution():
    p = VehicleParams()
    ct = 2000.0
    M, C, K = _matrices(p)
    C = C.copy()
    C[0, 0] += ct
    C[1, 1] += ct
    A = np.block([[np.zeros((4, 4)), np.eye(4)],
                  [-np.linalg.solve(M, K), -np.linalg.solve(M, C)]])
    lam, V = np.linalg.eig(A)
    j = int(np.argmax(np.abs(lam) * (lam.imag > 0) * (np.abs(V[0]) > np.abs(V[1]))))
    zeta_eig = -lam[j].real / abs(lam[j])
    # Start in the front wheel-hop mode alone; its free decay shows its damping ratio.
    s0 = 0.01 * np.real(V[:, j] / V[0, j])
    r = simulate_effects(p, FLAT, 10.0, [get_effect("tire_damping", c_front=ct, c_rear=ct)],
                         duration=0.4, rate=5000, x0=0.0, s0=s0)
    x1 = r.states[0, :, 0]
    peaks, _ = find_peaks(x1)
    ratio = x1[peaks[0]] / x1[peaks[1]]
    delta = np.log(ratio)
    zeta_sim = delta / np.sqrt(4 * np.pi**2 + delta**2)
    assert zeta_sim == pytest.approx(zeta_eig, rel=5e-3)
    # The tyre damper is what adds it: without it the wheel hop is markedly less damped.
    lam0 = np.linalg.eigvals(np.block([[np.zeros((4, 4)), np.eye(4)],
                                       [-np.linalg.solve(M, K),
                                        -np.linalg.solve(M, _matrices(p)[1])]]))
    hop0 = lam0[np.argsort(-np.abs(lam0))][:4]
    zeta0 = np.max(-hop0.real / np.abs(hop0))
    assert zeta_eig > zeta0 + 0.05


# -- tire_enveloping ------------------------------------------------------------------------
def test_tire_enveloping_of_a_random_road_filters_each_wave_by_its_sinc():
    # The patch average of cos(2 pi n x) is cos(2 pi n x) sinc(n l): a closed form per wave.
    from halfcar import ISO8608Road

    road = ISO8608Road("C", seed=1, start=-100.0)  # fully faded in over the window
    x = np.linspace(0.0, 20.0, 400)
    length = 0.3
    n, amp, phase = road._waves
    want = np.cos(2 * np.pi * (x[:, None] - road.start) * n + phase) @ (amp * np.sinc(n * length))
    got = patch_average(road, x, length)
    assert np.max(np.abs(got - want)) < 1e-4 * np.max(np.abs(want))
    assert np.std(got) < np.std(road(x))  # the short waves are filtered out


def test_tire_enveloping_of_the_parabola_is_its_moving_average():
    bump = ParabolicBump(0.04, 0.40, start=5.0)
    length = 0.2
    x = np.linspace(4.7, 5.7, 41)
    want = [quad(bump, xi - length / 2, xi + length / 2, points=[5.0, 5.4])[0] / length
            for xi in x]
    assert np.allclose(patch_average(bump, x, length), want, atol=1e-12)

    class Wrapped(Road):  # the same bump without a known antiderivative: numerical average
        def height(self, xx):
            return bump.height(xx)

    assert np.allclose(patch_average(Wrapped(), x, length), want, atol=2e-6)
    # In a drive, the tyres see the averaged profile and the body is excited less.
    r = simulate_effects(None, bump, effects=[get_effect("tire_enveloping",
                                                         patch_length=length)])
    xt = r.tyre_position[0]
    assert np.allclose(r.u[0, :, 0], patch_average(bump, xt[:, 0], length), atol=1e-15)
    assert r.u[0, :, 0].max() < 0.04 * 0.95
    lin = simulate(None, bump)
    assert np.abs(r.heave_acceleration).max() < 0.95 * np.abs(lin.heave_acceleration).max()


# -- wheel_liftoff --------------------------------------------------------------------------
def test_wheel_liftoff_is_linear_while_the_tyres_stay_loaded():
    lin = simulate()
    assert np.all(lin.tyre_force[0] > -lin.static_tyre_load()[0])  # never unloads
    r = simulate_effects(None, None, effects=[get_effect("wheel_liftoff", unload_factor=1.0)])
    # No wheel lifts, so the run keeps the road held on the refined sub-grid
    # (effects_sim.ROAD_HOLD_TOL): the exact solver's, far closer than the plain hold
    # between samples (which a lifted wheel would get).
    hold = simulate(method="foh")
    err = np.max(np.abs(r.states - lin.states))
    assert err <= 1e-4 * np.max(np.abs(lin.states))
    assert err < 0.1 * np.max(np.abs(hold.states - lin.states))


def test_wheel_liftoff_leaves_the_wheel_in_free_flight_over_a_big_fast_bump():
    p = VehicleParams()
    bump = ParabolicBump(0.06, 0.40)
    lin = simulate(p, bump, 3.0, rate=4000)
    load = lin.static_tyre_load()[0]
    assert np.min(lin.tyre_force[0] + load, axis=0).max() < 0  # the linear tyre pulls
    # Forces every fine step: between force evaluations the cancelled tyre would still feel
    # the road's kinks (the bump's end passes under the airborne wheel).
    r = simulate_effects(p, bump, 3.0, [get_effect("wheel_liftoff", unload_factor=1.0)],
                         rate=4000, max_step=1 / 4000)
    x1, x1dot = r.states[0, :, 0], r.states[0, :, 4]
    # The reported tyre force never pulls: total force = static + dynamic >= 0.
    assert np.min(r.tyre_force[0] + load) > -1e-6 * load.max()
    assert np.min(r.tyre_force[0] + load) < 1e-3 * load.max()  # and it does reach zero
    assert np.max(np.abs(x1 - lin.states[0, :, 0])) > 0.03 * np.max(np.abs(lin.states[0, :, 0]))
    # Airborne: the front tyre would be in tension. There the axle feels only gravity and
    # its suspension; about equilibrium (where the tyre carried the preload P) that is
    # m1 x1'' = -(kfs delta + bf delta') - P, checked on the simulated velocity.
    d, v = _compression(r)
    air = (p.kft * (r.u[0, :, 0] - x1) + load[0]) < 0
    accel = np.gradient(x1dot, r.t)
    susp = (-(p.kfs * d[:, 0] + p.bf * v[:, 0]) - load[0]) / p.m1
    inner = air & np.roll(air, 2) & np.roll(air, -2)  # away from take-off and touch-down
    assert inner.sum() > 40
    scale = np.max(np.abs(susp[inner]))
    assert np.max(np.abs(accel[inner] - susp[inner])) < 5e-3 * scale
    # With the linear tyre the same instants have a very different wheel acceleration.
    assert np.max(np.abs(np.gradient(lin.states[0, :, 4], lin.t)[inner] - susp[inner])) > scale


# -- coulomb_friction, damper_asymmetry, progressive_spring: energy balance ------------------
def test_coulomb_friction_dissipates_energy_at_the_rate_it_should():
    p = VehicleParams(bf=0.0, br=0.0)  # friction the only loss
    Fc, eps = 200.0, 0.02
    e = get_effect("coulomb_friction", force_front=Fc, force_rear=Fc, v_eps=eps)
    r = simulate_effects(p, FLAT, 10.0, [e], duration=3.0, rate=2000, x0=0.0,
                         s0=_released_body(p), max_step=0.0005)
    _, _, K = _matrices(p)
    E = _energy(r, K)
    _, v = _compression(r)
    power = np.sum(Fc * v * np.tanh(v / eps), axis=1)
    lost = cumulative_trapezoid(power, r.t, initial=0.0)
    assert E[0] - E[-1] > 0.5 * E[0]  # friction takes most of the energy
    assert np.max(np.abs((E[0] - E) - lost)) < 2e-3 * (E[0] - E[-1])


def test_damper_asymmetry_dissipates_with_its_rebound_and_compression_coefficients():
    p = VehicleParams()
    a = 0.5
    r = simulate_effects(p, FLAT, 10.0, [get_effect("damper_asymmetry", asymmetry=a)],
                         duration=2.0, rate=2000, x0=0.0, s0=_released_body(p),
                         max_step=0.0005)
    _, _, K = _matrices(p)
    E = _energy(r, K)
    _, v = _compression(r)
    b = np.array([p.bf, p.br])
    coeff = np.where(v > 0, b * (1 - a), b * (1 + a))  # compression / rebound
    lost = cumulative_trapezoid(np.sum(coeff * v**2, axis=1), r.t, initial=0.0)
    assert np.max(np.abs((E[0] - E) - lost)) < 2e-3 * (E[0] - E[-1])
    # The released body first rises: the suspension extends (rebound), and a stiffer
    # rebound damps that first swing more than the symmetric damper does.
    lin = simulate_effects(p, FLAT, 10.0, [get_effect("damper_asymmetry", asymmetry=0.0)],
                           duration=2.0, rate=2000, x0=0.0, s0=_released_body(p))
    first = r.t < 0.45
    assert r.states[0, first, 2].max() < lin.states[0, first, 2].max()


def test_progressive_spring_and_bump_stop_store_energy_as_their_potential():
    p = VehicleParams(bf=0.0, br=0.0)  # conservative: energy must stay constant
    k3, kbs, gap = 5e7, 3e5, 0.01
    e = get_effect("progressive_spring", k3_front=k3, k3_rear=k3, bumpstop_k=kbs,
                   bumpstop_gap=gap)
    r = simulate_effects(p, FLAT, 10.0, [e], duration=2.0, rate=2000, x0=0.0,
                         s0=_released_body(p, heave=-0.04, pitch=0.0))
    _, _, K = _matrices(p)
    d, _ = _compression(r)
    assert d.max() > gap + 0.005  # the bump stop is hit
    V = np.sum(k3 * d**4 / 4 + kbs * np.maximum(0.0, d - gap) ** 2 / 2, axis=1)
    E = _energy(r, K) + V
    assert np.max(np.abs(E - E[0])) < 2e-3 * E[0]
    assert V.max() > 0.1 * E[0]  # the nonlinear springs hold a real share of it
    # Hardening: the body bounces faster than on the linear springs.
    lin = simulate_effects(p, FLAT, 10.0, [get_effect("progressive_spring", k3_front=0.0,
                                                      k3_rear=0.0)],
                           duration=2.0, rate=2000, x0=0.0,
                           s0=_released_body(p, heave=-0.04, pitch=0.0))
    up = np.flatnonzero(np.diff(np.sign(r.states[0, :, 2])) > 0)[0]
    up_lin = np.flatnonzero(np.diff(np.sign(lin.states[0, :, 2])) > 0)[0]
    assert r.t[up] < 0.97 * lin.t[up_lin]


# -- sensor_offset and sensor_tilt ----------------------------------------------------------
def test_sensor_offset_sees_heave_plus_lever_arm_times_pitch_acceleration():
    x, z = 1.2, 0.4
    base = simulate_effects(None, None)
    r = simulate_effects(None, None, effects=[get_effect("sensor_offset", x=x, z=z)])
    assert np.array_equal(r.states, base.states)  # measurement only
    t = np.arange(0.5, 4.0, 0.01)
    obs = observe(r, t)
    want = np.interp(t, r.t, r.heave_acceleration[0] + x * r.pitch_acceleration[0])
    assert np.max(np.abs(obs["vertical_acceleration"] - want)) < 1e-2 * np.max(np.abs(want))
    at_cog = observe(r, t, effects=[])
    assert np.max(np.abs(obs["vertical_acceleration"] - at_cog["vertical_acceleration"])) > 0.3
    # In the body frame the lever arm adds exactly alpha x r + omega x (omega x r):
    # (-z phi'' - x phi'^2, 0, x phi'' - z phi'^2), the centripetal part included.
    pa = np.interp(t, r.t, r.pitch_acceleration[0])
    w2 = np.interp(t, r.t, r.pitch_rate[0]) ** 2
    diff = obs["accel"] - at_cog["accel"]
    assert np.allclose(diff[:, 0], -z * pa - x * w2, atol=1e-9)
    assert np.allclose(diff[:, 2], x * pa - z * w2, atol=1e-9)
    assert np.allclose(diff[:, 1], 0.0, atol=1e-12)


def test_sensor_tilt_rotates_gravity_into_x():
    th = 0.1
    e = get_effect("sensor_tilt", pitch=th)
    rest = simulate_effects(None, FLAT, 10.0, [e], duration=1.0, x0=0.0)
    obs = observe(rest, np.linspace(0, 1, 11))
    assert np.allclose(obs["accel"], [-GRAVITY * np.sin(th), 0.0, GRAVITY * np.cos(th)],
                       atol=1e-9)
    drive = simulate_effects(None, None, effects=[e])
    t = np.arange(0.5, 4.0, 0.1)
    tilted, level = observe(drive, t), observe(drive, t, effects=[])
    ax, az = level["accel"][:, 0], level["accel"][:, 2]
    assert np.allclose(tilted["accel"][:, 0], ax * np.cos(th) - az * np.sin(th), atol=1e-9)
    assert np.allclose(tilted["accel"][:, 2], ax * np.sin(th) + az * np.cos(th), atol=1e-9)
    assert np.allclose(tilted["sensor_pitch"], level["pitch"] - th)
    assert np.allclose(tilted["pitch"], level["pitch"])


# -- braking_pitch --------------------------------------------------------------------------
#: Level road whose reference (where a braking drive's speed is stated) is the start, x = 0.
LEVEL_FROM_0 = Step(height_m=0.0, at=0.0)


def test_braking_pitch_settles_to_the_static_load_transfer_pitch():
    p = VehicleParams(bf=15000.0, br=15000.0)  # settles quickly
    a, h, v0, onset = 3.0, 0.7, 15.0, 0.2
    e = get_effect("braking_pitch", decel=a, h_cg=h, onset=onset)
    r = simulate_effects(p, LEVEL_FROM_0, v0, [e], duration=4.0, rate=1000, x0=0.0)
    # Static: springs and tyres in series carry the moment -m3 a h (nose-down).
    kf = p.kfs * p.kft / (p.kfs + p.kft)
    kr = p.krs * p.krt / (p.krs + p.krt)
    L = p.lf + p.lr
    phi_static = -p.m3 * a * h * (kf + kr) / (kf * kr * L**2)
    late = r.t > 3.5
    assert r.pitch[0, late] == pytest.approx(phi_static, rel=2e-3)
    assert phi_static < 0
    # The wheels move as v0 t - a (t - onset)^2 / 2 after the onset.
    tau = np.clip(r.t - onset, 0.0, None)
    assert np.allclose(r.tyre_position[0, :, 0], v0 * r.t - 0.5 * a * tau**2)
    assert np.allclose(r.tyre_position[0, :, 1], r.tyre_position[0, :, 0] - L)
    # The IMU feels the deceleration along its (pitched) x axis.
    obs = observe(r, r.t[late])
    phi = r.pitch[0, late]
    assert np.allclose(obs["accel"][:, 0], -a * np.cos(phi) + GRAVITY * np.sin(phi), atol=1e-6)
    assert np.allclose(obs["longitudinal_acceleration"], -a)


def test_braking_under_way_at_the_start_begins_in_its_static_pitch():
    p = VehicleParams()
    a, h = 2.0, 0.6
    r = simulate_effects(p, LEVEL_FROM_0, 10.0,
                         [get_effect("braking_pitch", decel=a, h_cg=h, onset=0.0)],
                         duration=2.0, x0=0.0)
    kf = p.kfs * p.kft / (p.kfs + p.kft)
    kr = p.krs * p.krt / (p.krs + p.krt)
    phi_static = -p.m3 * a * h * (kf + kr) / (kf * kr * (p.lf + p.lr) ** 2)
    assert r.pitch[0, 0] == pytest.approx(phi_static, rel=1e-9)
    assert np.max(np.abs(r.pitch[0] - phi_static)) < 1e-6 * abs(phi_static)  # no transient
    assert np.max(np.abs(r.pitch_rate[0])) < 1e-9


def test_braking_to_a_stop_ends_the_moment_and_the_motion():
    a, v0 = 4.0, 2.0
    r = simulate_effects(None, LEVEL_FROM_0, v0, [get_effect("braking_pitch", decel=a, onset=0.0)],
                         duration=3.0, x0=0.0)
    t_stop = v0 / a
    stopped = r.t > t_stop + 1e-9
    assert np.allclose(r.tyre_position[0, stopped, 0], v0**2 / (2 * a))
    assert np.all(r.longitudinal_acceleration[0, stopped] == 0.0)
    assert np.all(r.force[0, stopped, 3] == 0.0)
    assert np.all(r.force[0, r.t < t_stop - 1e-3, 3] < 0)


# -- extra states ---------------------------------------------------------------------------
def test_an_effect_with_its_own_state_is_integrated():
    from halfcar.effects import Effect, EffectParameter

    class BodyAnchor(Effect):
        """A spring k from the body to a state z that integrates the body's heave rate."""

        name = "body_anchor_test"
        n_states = 1
        parameters = {"k": EffectParameter(5e4, 0.0, 1e6, "N/m", "anchor stiffness")}

        def force(self, ctx, t, q, qdot, u, udot, z=None):
            f = np.zeros(q.shape)
            f[..., 2] = -ctx.v["k"] * z[..., 0]
            return f

        def state_derivative(self, ctx, t, q, qdot, u, udot, z):
            return qdot[..., 2:3]

    p = VehicleParams()
    k = 5e4
    s0 = _released_body(p, heave=0.0, pitch=0.0)
    s0[6] = 0.2  # the body starts moving up
    r = simulate_effects(p, FLAT, 10.0, [BodyAnchor(k=k)], duration=1.5, rate=1000, x0=0.0,
                         s0=s0, max_step=0.001)
    x3 = r.states[0, :, 2]
    assert np.max(np.abs(r.extra_states[0, :, 0] - x3)) < 1e-3 * np.max(np.abs(x3))
    # z = x3, so the anchor is a body spring k: the linear system with K[2, 2] + k.
    M, C, K = _matrices(p)
    K = K.copy()
    K[2, 2] += k
    A = np.block([[np.zeros((4, 4)), np.eye(4)],
                  [-np.linalg.solve(M, K), -np.linalg.solve(M, C)]])
    want = np.array([scipy.linalg.expm(A * ti) @ s0 for ti in r.t[::50]])
    assert np.max(np.abs(want[:, 2] - x3[::50])) < 1e-3 * np.max(np.abs(x3))
