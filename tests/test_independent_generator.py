"""The independent drive generator (tests/indep) against closed forms and the project's solver.

(a) With every effect off it reproduces ``halfcar.simulate`` -- an exact discretisation --
    to 1e-6 of each state's peak: two solvers written apart agree.
(b) Each effect changes the response in the physically expected direction and size, checked
    against a closed form or the energy balance of the generator's own force laws.
Plus the sensor chain (gain and phase of its low-pass, signs of REP-103) and the bag writer.
"""

import math

import numpy as np
import pytest
from indep import Car, Effects, Motion, integrate
from indep.car import G
from indep.effects import (
    Bump,
    bump_patch_mean,
    damper_force,
    friction_force,
    spring_force,
)
from indep.sensor import IDEAL, SensorChain, lowpass, measure, true_imu
from indep.writer import read_bag, write_bag
from scipy.integrate import quad

SPEED = 4.57 / 3.6
RUN = {"t_bump": 0.5, "duration": 4.0, "rtol": 1e-9, "atol": 1e-11}
_cache = {}


def run(fx=None, speed=SPEED, car=None, **kw):
    key = (fx, speed, car, tuple(sorted(kw.items())))
    if key not in _cache:
        _cache[key] = integrate(car or Car(), fx or Effects(), speed=speed, **{**RUN, **kw})
    return _cache[key]


# -- (a) two solvers agree ------------------------------------------------------------------------


def test_linear_car_reproduces_the_projects_exact_solver():
    import halfcar

    ref = halfcar.simulate(speed=SPEED, rate=1000.0, oversample=64)
    m = integrate(Car(), speed=SPEED, t_bump=0.5, duration=float(ref.t[-1]), rate=1000.0)
    mine, theirs = m.about_static, ref.states[0]
    assert mine.shape == theirs.shape
    rel = np.abs(mine - theirs).max(axis=0) / np.abs(theirs).max(axis=0)
    assert np.all(rel < 1e-6), dict(zip(halfcar.vehicle.model.STATE_NAMES, rel, strict=True))
    # The accelerations (from the generator's own force balance) agree as well.
    for mine_a, theirs_a in ((m.qdd[2], ref.heave_acceleration[0]),
                             (m.qdd[3], ref.pitch_acceleration[0])):
        assert np.abs(mine_a - theirs_a).max() < 1e-6 * np.abs(theirs_a).max()


def test_static_sag_is_the_force_balance_of_table_3():
    m = run()
    c = Car()
    # Closed form: each axle carries its share of the body plus its own mass.
    load_f = (c.m3 * c.lr / c.wheelbase + c.m1) * G
    load_r = (c.m3 * c.lf / c.wheelbase + c.m2) * G
    assert m.tyre[0, 0] == pytest.approx(load_f, rel=1e-9)
    assert m.tyre[1, 0] == pytest.approx(load_r, rel=1e-9)
    assert m.meta["ride"][0] == pytest.approx((load_f - c.m1 * G) / c.kfs, rel=1e-9)
    assert m.meta["ride"][1] == pytest.approx((load_r - c.m2 * G) / c.krs, rel=1e-9)
    # The README's numbers: 85.8 mm front, 42.9 mm rear, 0.863 deg nose-down.
    assert 1e3 * m.meta["ride"][0] == pytest.approx(85.8, abs=0.05)
    assert math.degrees(m.pitch_rest) == pytest.approx(-0.863, abs=0.001)


# -- (b) each effect, physically ------------------------------------------------------------------


def energy_balance(m: Motion, fx: Effects, car=None):
    """``(E(t_end) - E(0), int P_road - P_dissipated + P_brake dt, int |P_road| dt)``."""
    c = car or Car()
    bump = Bump()
    x1, x2, x3, ph = m.q
    v1, v2, v3, w = m.qd
    df, dr = x1 - x3 - c.lf * ph, x2 - x3 + c.lr * ph
    vf, vr = v1 - v3 - c.lf * w, v2 - v3 + c.lr * w
    speed = np.gradient(m.front_position, m.t)
    _, sf = bump.height_slope(m.front_position, fx.patch_length)
    _, sr = bump.height_slope(m.front_position - c.wheelbase, fx.patch_length)
    uf_dot, ur_dot = sf * speed, sr * speed
    cf, cr = m.road[0] - x1, m.road[1] - x2
    ride = m.meta["ride"]

    def tyre_pot(k, comp):
        return 0.5 * k * (np.maximum(comp, 0.0) if fx.unilateral_tyre else comp) ** 2

    E = (0.5 * (c.m1 * v1**2 + c.m2 * v2**2 + c.m3 * v3**2 + c.I3 * w**2)
         + G * (c.m1 * x1 + c.m2 * x2 + c.m3 * x3)
         + 0.5 * c.kfs * df**2 + 0.25 * fx.cubic_front * (df - ride[0]) ** 4
         + 0.5 * c.krs * dr**2 + 0.25 * fx.cubic_rear * (dr - ride[1]) ** 4
         + tyre_pot(c.kft, cf) + tyre_pot(c.krt, cr))
    # The static preload's work is P0 (u_end - u_start) = 0 exactly; only the rest is summed
    # (the road's slope jumps at the bump's edges, where a quadrature of P0 u' would err).
    p_road = (m.tyre[0] - m.tyre[0, 0]) * uf_dot + (m.tyre[1] - m.tyre[1, 0]) * ur_dot
    p_diss = ((damper_force(c.bf, fx.rebound_ratio, vf)
               + friction_force(fx.friction_front, fx.friction_eps, vf)) * vf
              + (damper_force(c.br, fx.rebound_ratio, vr)
                 + friction_force(fx.friction_rear, fx.friction_eps, vr)) * vr
              + fx.tyre_damping_front * (uf_dot - v1) ** 2
              + fx.tyre_damping_rear * (ur_dot - v2) ** 2)
    p_brake = c.m3 * m.ax * fx.cg_height * w  # moment -m3 a h times pitch rate
    net = np.trapezoid(p_road - p_diss + p_brake, m.t)
    diss = np.trapezoid(p_diss, m.t)
    return E[-1] - E[0], net, diss + np.trapezoid(np.abs(p_road), m.t), diss


EFFECTS = {
    "none": Effects(),
    "damper_asymmetry": Effects(rebound_ratio=3.0),
    "progressive_spring": Effects(cubic_front=4e7, cubic_rear=4e7),
    "tire_enveloping": Effects(patch_length=0.2),
    "coulomb_friction": Effects(friction_front=200.0, friction_rear=200.0),
    "tire_damping": Effects(tyre_damping_front=3000.0, tyre_damping_rear=3000.0),
    "wheel_liftoff": Effects(unilateral_tyre=True),
    "braking_pitch": Effects(decel=1.0, cg_height=0.7),
}


@pytest.mark.parametrize("name", list(EFFECTS))
def test_energy_balance_of_every_effect(name):
    """Energy in from the road = stored + dissipated (+ braking's work), to 1e-3 of the flows:
    the right-hand side is the gradient of the potentials it claims, with the losses it
    claims, and the integrator keeps it."""
    fx = EFFECTS[name]
    speed = 8.0 if name == "wheel_liftoff" else 3.0
    m = run(fx, speed=speed, rate=20000.0)  # a fine grid for the quadrature of the powers
    dE, net, scale, diss = energy_balance(m, fx)
    assert abs(dE - net) < 1e-3 * scale, (dE, net, scale)
    assert diss > 0  # every drive loses energy in its dampers


def test_damper_asymmetry_is_a_rebound_to_compression_ratio_and_jacks_the_body_down():
    assert damper_force(5000.0, 3.0, -0.1) / damper_force(5000.0, 3.0, 0.1) == pytest.approx(-3.0)
    # The mean coefficient stays b: a symmetric oscillation sees the datasheet damper.
    assert damper_force(5000.0, 3.0, 0.1) - damper_force(5000.0, 3.0, -0.1) == \
        pytest.approx(2 * 5000.0 * 0.1)
    lin, asym = run(speed=3.0), run(EFFECTS["damper_asymmetry"], speed=3.0)
    # Stiffer rebound than compression: the body cannot extend as fast as it is pushed
    # down, so on average over the passage it sits lower ("jacking down").
    passage = (lin.t > 0.5) & (lin.t < 2.0)
    h_lin = (lin.q[2] - lin.q_static[2])[passage].mean()
    h_asym = (asym.q[2] - asym.q_static[2])[passage].mean()
    assert h_asym < h_lin - 1e-4


def test_progressive_spring_keeps_the_sag_and_stiffens_the_suspension():
    fx = EFFECTS["progressive_spring"]
    lin, prog = run(speed=3.0), run(fx, speed=3.0)
    np.testing.assert_allclose(prog.q_static, lin.q_static, rtol=1e-12, atol=1e-15)
    d = 0.02  # closed form of the law: k (ride + d) + k3 d^3
    assert spring_force(1e5, 4e7, 0.1 + d, 0.1) == pytest.approx(1e5 * 0.12 + 4e7 * d**3)
    travel = (lin.q[0] - lin.q[2] - Car().lf * lin.q[3]) - lin.meta["ride"][0]
    travel_p = (prog.q[0] - prog.q[2] - Car().lf * prog.q[3]) - prog.meta["ride"][0]
    assert np.abs(travel_p).max() < np.abs(travel).max()  # stiffer: less travel
    assert np.abs(prog.qdd[2]).max() > np.abs(lin.qdd[2]).max()  # ... and a harder ride


def test_patch_mean_is_the_average_of_the_bump_over_the_patch():
    bump, length = Bump(), 0.2
    for x in (4.85, 4.95, 5.05, 5.2, 5.38, 5.5):
        num = quad(lambda s: bump.height_slope(s)[0], x - length / 2, x + length / 2,
                   points=[5.0, 5.4])[0] / length
        assert bump_patch_mean(bump, x, length) == pytest.approx(num, abs=1e-12)
    xs = np.linspace(4.0, 6.0, 40001)
    eff = bump_patch_mean(bump, xs, length)
    # Volume is conserved (2/3 H w), the peak falls, the input is longer.
    assert np.trapezoid(eff, xs) == pytest.approx(2 / 3 * 0.04 * 0.4, rel=1e-6)
    assert eff.max() < 0.04 and np.count_nonzero(eff) > np.count_nonzero(bump.height_slope(xs)[0])
    lin, env = run(speed=3.0), run(EFFECTS["tire_enveloping"], speed=3.0)
    assert np.abs(env.qdd[2]).max() < 0.95 * np.abs(lin.qdd[2]).max()  # a gentler bump


def test_unilateral_tyre_lifts_off_only_when_the_linear_tyre_would_pull():
    slow_lin, slow = run(speed=SPEED), run(EFFECTS["wheel_liftoff"], speed=SPEED)
    assert slow_lin.tyre.min() > 0 and not slow.airborne
    np.testing.assert_allclose(slow.q, slow_lin.q, atol=1e-9)  # never unloads: identical
    fast_lin, fast = run(speed=8.0), run(EFFECTS["wheel_liftoff"], speed=8.0)
    assert fast_lin.tyre.min() < 0  # the linear tyre would pull the wheel down
    assert fast.airborne and fast.tyre.min() >= 0.0  # this one lets go
    # Off the road the wheel is in free flight under gravity and its suspension only.
    off = fast.tyre[0] == 0.0
    assert off.any() and np.abs(fast.q[0] - fast.q_static[0]).max() > \
        np.abs(fast_lin.q[0] - fast_lin.q_static[0]).max()


def test_coulomb_friction_dissipates_about_F_times_the_travel():
    fx = EFFECTS["coulomb_friction"]
    m = run(fx, speed=3.0)
    c = Car()
    vf = m.qd[0] - m.qd[2] - c.lf * m.qd[3]
    vr = m.qd[1] - m.qd[2] + c.lr * m.qd[3]
    work = np.trapezoid(friction_force(200.0, fx.friction_eps, vf) * vf
                        + friction_force(200.0, fx.friction_eps, vr) * vr, m.t)
    travel = np.trapezoid(np.abs(vf) + np.abs(vr), m.t)
    assert 0.9 * 200.0 * travel < work < 200.0 * travel  # F v^2/sqrt(v^2+eps^2) <= F |v|
    lin = run(speed=3.0)
    tail = m.t > 3.0
    assert np.std(m.q[2][tail]) < np.std(lin.q[2][tail])  # the body settles sooner


def test_tyre_damping_damps_the_wheel_hop():
    lin, td = run(speed=3.0), run(EFFECTS["tire_damping"], speed=3.0)
    hop = (lin.t > 1.6) & (lin.t < 2.2)  # just after the rear axle leaves the bump
    assert np.std(td.qd[1][hop]) < 0.8 * np.std(lin.qd[1][hop])
    # Body modes are barely touched: the peak body heave moves by a few per cent only.
    assert np.abs(td.q[2] - td.q_static[2]).max() == pytest.approx(
        np.abs(lin.q[2] - lin.q_static[2]).max(), rel=0.05)


def test_braking_pitches_the_body_by_the_load_transfer_and_slows_the_car():
    a, h = 1.0, 0.7
    m = run(EFFECTS["braking_pitch"], speed=3.0)
    c = Car()
    kf = c.kfs * c.kft / (c.kfs + c.kft)  # suspension and tyre in series
    kr = c.krs * c.krt / (c.krs + c.krt)
    pitch = -c.m3 * a * h * (kf + kr) / (kf * kr * c.wheelbase**2)
    assert m.q_static[3] - m.pitch_rest == pytest.approx(pitch, rel=1e-6)
    # The front tyre meets the bump at t_bump with the stated speed, having started faster.
    i = np.searchsorted(m.t, RUN["t_bump"])
    assert m.front_position[i] == pytest.approx(Bump().start, abs=1e-9)
    assert np.gradient(m.front_position, m.t)[i] == pytest.approx(3.0, abs=1e-3)
    # A level phone reads -a along x (and a little gravity through the nose-down pitch).
    s = measure(m, EFFECTS["braking_pitch"], IDEAL)
    pre = s.stamps < 0.4
    expect = -a * math.cos(pitch) + G * math.sin(pitch)
    np.testing.assert_allclose(s.accel[pre, 0], expect, atol=1e-6)


def test_sensor_lever_arm_and_tilt_match_rigid_body_kinematics():
    m = run(speed=3.0)
    f0, g0, _ = true_imu(m, Effects())
    f1, g1, _ = true_imu(m, Effects(sensor_x=0.8, sensor_z=0.3))
    ph, w, al = m.q[3] - m.pitch_rest, m.qd[3], m.qdd[3]
    # To first order in the small pitch: z gains x phi'' - z phi'^2, x gains -z phi'' - x phi'^2.
    np.testing.assert_allclose(f1[:, 2] - f0[:, 2], 0.8 * al - 0.3 * w**2, atol=2e-2 * 0.8
                               * np.abs(al).max() * np.abs(ph).max() + 1e-9)
    np.testing.assert_allclose(f1[:, 0] - f0[:, 0], -0.3 * al - 0.8 * w**2,
                               atol=0.05 * np.abs(al).max() * 0.3)
    np.testing.assert_array_equal(g1, g0)  # a rigid body turns at one rate everywhere
    th = 0.04
    f2, _, _ = true_imu(m, Effects(sensor_tilt=th))
    # At rest (before the bump) the tilted phone reads gravity rotated: (-g sin th, 0, g cos th).
    np.testing.assert_allclose(f2[0], [-G * math.sin(th), 0.0, G * math.cos(th)], atol=1e-9)
    np.testing.assert_allclose(f0[0], [0.0, 0.0, G], atol=1e-9)  # level at rest: +g on z
    np.testing.assert_allclose(g0[:, 1], -m.qd[3])  # REP-103: gyro_y = -phi'


# -- the sensor chain and the writer --------------------------------------------------------------


def test_lowpass_has_the_gain_and_phase_of_a_second_order_filter_at_cutoff():
    fs, fc = 4000.0, 20.0
    t = np.arange(0, 2.0, 1 / fs)
    y = lowpass(t, np.sin(2 * np.pi * fc * t)[:, None], fc, 0.707)[:, 0]
    late = t > 1.0
    ref_c, ref_s = np.cos(2 * np.pi * fc * t[late]), np.sin(2 * np.pi * fc * t[late])
    a = 2 * np.mean(y[late] * ref_s)
    b = 2 * np.mean(y[late] * ref_c)
    assert math.hypot(a, b) == pytest.approx(1 / (2 * 0.707), rel=1e-3)  # |H(j wn)| = 1/(2 zeta)
    assert math.degrees(math.atan2(b, a)) == pytest.approx(-90.0, abs=0.2)
    # DC passes: gravity on z is untouched.
    assert lowpass(t, np.full((t.size, 1), G), fc, 0.707)[-1, 0] == pytest.approx(G, rel=1e-12)


def test_phone_chain_jitters_drops_biases_and_lags(tmp_path):
    m = run(speed=3.0)
    chain = SensorChain("t", 10.0, cutoff=20.0, jitter=0.004, drop=0.1, latency=0.02,
                        fusion_lag=0.2)
    s = measure(m, Effects(), chain, seed=3)
    steps = np.diff(s.truth["instants"])
    assert 0.08 < np.median(steps) < 0.12 and steps.max() > 0.15  # drops leave gaps
    assert 0.001 < np.std(steps[steps < 0.15]) < 0.01  # ~ sqrt(2) x 4 ms
    np.testing.assert_allclose(s.stamps - s.truth["instants"], 0.02)
    assert s.accel[:, 2].mean() == pytest.approx(G, abs=0.3)  # +g on z at rest, REP-103
    # The orientation lags the true attitude: compare the angle with the truth near the bump.
    ang = 2 * np.arctan2(s.orientation[:, 1], s.orientation[:, 3])
    assert np.abs(ang - s.truth["pitch"]).max() > 1e-4
    ideal = measure(m, Effects(), IDEAL)
    np.testing.assert_allclose(ideal.stamps, np.arange(ideal.stamps.size) / IDEAL.rate)
    assert ideal.orientation is None
    path = write_bag(tmp_path / "bag", s, noise=(0.03, 0.003))
    st, acc, gyr, quat = read_bag(path)
    np.testing.assert_allclose(st, s.stamps, atol=1e-6)
    np.testing.assert_allclose(acc, s.accel)
    np.testing.assert_allclose(gyr, s.gyro)
    np.testing.assert_allclose(quat, s.orientation)
    with pytest.raises(FileExistsError):
        write_bag(path, s)


def test_scenario_says_only_what_a_user_knows(tmp_path):
    import yaml
    from indep.cases import MAGNITUDES, Case, build, controls

    case = Case("damper_asymmetry", "damper_asymmetry", MAGNITUDES["damper_asymmetry"][0][1],
                "R=3", 3.0, "phone10_lpf20", 5)
    info = build(case, tmp_path / "a")
    s = yaml.safe_load(info["scenario"].read_text())
    assert set(s) == {"name", "vehicle", "speed", "road", "imu"}  # no effects, no sensor chain
    assert s["imu"]["mount"] == {"position": [0.0, 0.0, 0.0], "rpy_deg": [0.0, 0.0, 0.0]}
    off = [s["vehicle"][k] / getattr(Car(), k) - 1 for k in ("kfs", "krs", "bf", "br")]
    assert all(abs(e) <= 0.1 for e in off) and any(abs(e) > 0.01 for e in off)
    assert s["speed"] == pytest.approx(3.0, rel=0.08) and s["speed"] != 3.0
    # The second control is another car, not another starting guess: its scenario is Table 3.
    ctl = controls("phone10_nolpf", 5)[1]
    info = build(ctl, tmp_path / "b")
    s = yaml.safe_load(info["scenario"].read_text())
    assert s["vehicle"]["kfs"] == pytest.approx(Car().kfs) and ctl.car.kfs == 1.2 * Car().kfs


def test_the_generator_does_not_import_the_project():
    """Independence, checked: loading every generator module pulls in no ``halfcar`` module."""
    import subprocess
    import sys
    from pathlib import Path

    code = ("import sys; import indep, indep.cases, indep.writer, indep.adapter; "
            "bad = sorted(m for m in sys.modules if m.split('.')[0] == 'halfcar'); "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True,
                   cwd=Path(__file__).resolve().parent)


def test_out_of_library_laws_digressive_damper_and_bump_stop():
    """The generator's effects outside the project's library (for the honesty bench)."""
    b, knee, r = 5000.0, 0.1, 0.3
    # below the knee the plain law, beyond it the slope falls to r x (both directions)
    assert damper_force(b, 1.0, 0.05, knee, r) == pytest.approx(damper_force(b, 1.0, 0.05))
    assert damper_force(b, 1.0, 0.3, knee, r) == pytest.approx(b * (knee + r * 0.2))
    assert damper_force(b, 1.0, -0.3, knee, r) == pytest.approx(-b * (knee + r * 0.2))
    # a bump stop of 2e5 N/m engaging 1 cm past ride height
    assert spring_force(1e5, 0.0, 0.105, 0.1, 0.01, 2e5) == pytest.approx(1e5 * 0.105)
    assert spring_force(1e5, 0.0, 0.13, 0.1, 0.01, 2e5) == pytest.approx(1e5 * 0.13 + 2e5 * 0.02)
    lin = run(speed=6.0)
    stop = run(Effects(bump_stop_gap=0.005, bump_stop_k=3e5), speed=6.0)
    np.testing.assert_allclose(stop.q_static, lin.q_static, rtol=1e-12, atol=1e-15)
    travel = (lin.q[0] - lin.q[2] - Car().lf * lin.q[3]) - lin.meta["ride"][0]
    travel_s = (stop.q[0] - stop.q[2] - Car().lf * stop.q[3]) - stop.meta["ride"][0]
    assert travel_s.max() < travel.max()  # the stop limits compression
