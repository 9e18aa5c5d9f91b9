"""IMU synthesis against independent rigid-body kinematics, REP-103 signs and noise statistics."""

import math

import numpy as np
import pytest

from halfcar import VehicleParams
from halfcar.roads.profiles import ParabolicBump
from halfcar.sim.imu import ImuMount, ImuNoise, specific_force, synthesize_imu
from halfcar.sim.response import Response
from halfcar.sim.solver import simulate
from halfcar.vehicle.params import GRAVITY, second_order

G = GRAVITY


def _rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _rot_y(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _static_response(u_front, u_rear, n=50, params=None):
    """A vehicle standing still on road heights ``u``: the static state K q = Kt u."""
    params = params or VehicleParams()
    sys = second_order(params)
    q = np.linalg.solve(sys.K[0], sys.Kt[0] @ np.array([u_front, u_rear]))
    states = np.tile(np.concatenate([q, np.zeros(4)]), (1, n, 1))
    u = np.tile([u_front, u_rear], (1, n, 1))
    return Response(t=np.arange(n) * 0.01, states=states, u=u, params=params)


def test_at_rest_reads_plus_g_on_z():
    r = _static_response(0.0, 0.0)
    imu, truth = synthesize_imu(r, rate=20.0, with_orientation=True)
    np.testing.assert_allclose(imu.accel, np.tile([0, 0, G], (len(imu), 1)), atol=1e-12)
    np.testing.assert_allclose(imu.gyro, 0.0, atol=1e-15)
    np.testing.assert_allclose(imu.orientation, np.tile([0, 0, 0, 1], (len(imu), 1)), atol=1e-15)


def test_static_nose_up_pitch_rep103_mapping():
    r = _static_response(0.10, 0.0)  # front wheel on a 10 cm block: nose up
    phi = float(r.pitch[0, 0])
    assert phi > 0.02  # paper sign: + nose-up
    np.testing.assert_allclose(r.heave_acceleration, 0, atol=1e-9)  # really static
    imu, truth = synthesize_imu(r, rate=20.0, with_orientation=True)
    # Nose-up: gravity's reaction tips forward in the body frame, a positive x reading.
    np.testing.assert_allclose(imu.accel[:, 0], G * math.sin(phi), rtol=1e-9)
    np.testing.assert_allclose(imu.accel[:, 2], G * math.cos(phi), rtol=1e-9)
    # REP-103 pitch about +y is -phi: quaternion (0, sin(-phi/2), 0, cos(-phi/2)).
    np.testing.assert_allclose(imu.orientation[0], [0, math.sin(-phi / 2), 0, math.cos(phi / 2)],
                               atol=1e-12)
    np.testing.assert_allclose(truth.pitch_rep103, -phi, rtol=1e-12)


def test_gyro_y_is_minus_pitch_rate_over_the_bump():
    r = simulate(VehicleParams(), ParabolicBump())
    imu, truth = synthesize_imu(r, rate=200.0)
    expected = -np.interp(imu.t, r.t, r.pitch_rate[0])
    np.testing.assert_allclose(imu.gyro[:, 1], expected, atol=1e-12)
    np.testing.assert_allclose(imu.gyro[:, [0, 2]], 0.0, atol=1e-15)
    assert np.abs(expected).max() > 0.05
    # Integrating the gyro gives the REP-103 pitch, -phi.
    theta = np.concatenate([[0], np.cumsum(0.5 * (imu.gyro[1:, 1] + imu.gyro[:-1, 1])
                                           * np.diff(imu.t))])
    assert np.max(np.abs(theta + np.interp(imu.t, r.t, r.pitch[0]))) < 2e-3 * np.abs(
        r.pitch).max()


def _analytic_motion(t):
    """A smooth planar motion: pitch, heave and surge with their exact derivatives."""
    phi = 0.08 * np.sin(3 * t) + 0.02
    x3 = 0.03 * np.sin(5 * t + 0.3)
    X = 1.5 * t + 0.4 * t**2
    return phi, x3, X


def _numeric_derivatives(f, t, h=1e-4):
    f0, fp, fm = f(t), f(t + h), f(t - h)
    return [(a, (b - c) / (2 * h), (b - 2 * a + c) / h**2) for a, b, c in zip(f0, fp, fm,
                                                                                strict=True)]


@pytest.mark.parametrize("r", [(1.2, 0.0, 0.0), (-0.8, 0.3, 0.5), (0.0, 0.0, 0.0)])
def test_specific_force_equals_independent_rigid_body_kinematics(r):
    t = np.linspace(0, 2, 41)
    (phi, dphi, ddphi), (x3, _, ddx3), (_, _, ddX) = _numeric_derivatives(_analytic_motion, t)
    kin = {"pitch": phi, "pitch_rate": dphi, "pitch_acceleration": ddphi,
           "heave_acceleration": ddx3, "longitudinal_acceleration": ddX}
    accel, gyro, quat, vertical = specific_force(kin, ImuMount(position=r))

    # Independent route: the IMU point's world position, differentiated twice; the body
    # axes in the world for a nose-up pitch phi are ex = (cos, 0, sin), ez = (-sin, 0, cos).
    def point(tt):
        p, z, X = _analytic_motion(tt)
        return [X + r[0] * np.cos(p) - r[2] * np.sin(p), r[1] + 0 * tt,
                z + r[0] * np.sin(p) + r[2] * np.cos(p)]

    acc_world = np.stack([d[2] for d in _numeric_derivatives(point, t)], axis=1)
    f_world = acc_world + [0, 0, G]
    ex = np.stack([np.cos(phi), 0 * phi, np.sin(phi)], axis=1)
    ez = np.stack([-np.sin(phi), 0 * phi, np.cos(phi)], axis=1)
    f_body = np.stack([np.sum(f_world * ex, 1), f_world[:, 1], np.sum(f_world * ez, 1)], 1)
    np.testing.assert_allclose(accel, f_body, atol=2e-5)
    np.testing.assert_allclose(gyro, np.stack([0 * t, -dphi, 0 * t], 1), atol=1e-12)
    np.testing.assert_allclose(vertical, acc_world[:, 2], atol=2e-5)
    if r[1] == r[2] == 0:  # a point x ahead: heave + x (cos phi phi'' - sin phi phi'^2)
        np.testing.assert_allclose(
            vertical, ddx3 + r[0] * (np.cos(phi) * ddphi - np.sin(phi) * dphi**2), atol=1e-9)


def test_lever_arm_over_bump_adds_x_times_pitch_acceleration():
    resp = simulate(VehicleParams(), ParabolicBump())
    x = 1.0
    _, truth = synthesize_imu(resp, rate=1000.0, mount=ImuMount(position=(x, 0.0, 0.0)))
    small_angle = np.interp(truth.t, resp.t, resp.acceleration_at(x)[0])
    # Exact rigid-body vs the small-angle body point: they differ by O(phi) terms only.
    assert np.max(np.abs(truth.vertical_acceleration - small_angle)) < 0.02 * np.abs(
        small_angle).max()
    np.testing.assert_allclose(truth.heave_acceleration,
                               np.interp(truth.t, resp.t, resp.heave_acceleration[0]), atol=1e-12)
    assert np.abs(small_angle - truth.heave_acceleration).max() > 0.3  # the lever arm matters


@pytest.mark.parametrize("rpy", [(0.3, 0.0, 0.0), (0.0, -0.4, 0.0), (0.1, 0.2, 1.3),
                                 (math.pi / 2, 0.0, 0.0), (0.0, math.pi / 2, 0.0)])
def test_mount_rotation_rotates_the_readings(rpy):
    resp = simulate(VehicleParams(), ParabolicBump())
    level, _ = synthesize_imu(resp, rate=50.0, with_orientation=True)
    turned, _ = synthesize_imu(resp, rate=50.0, mount=ImuMount(rpy=rpy), with_orientation=True)
    R = _rot_z(rpy[2]) @ _rot_y(rpy[1]) @ _rot_x(rpy[0])  # REP-103: fixed-axis roll, pitch, yaw
    np.testing.assert_allclose(turned.accel, level.accel @ R, atol=1e-12)  # R^T a per row
    np.testing.assert_allclose(turned.gyro, level.gyro @ R, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(turned.accel, axis=1),
                               np.linalg.norm(level.accel, axis=1), rtol=1e-12)
    # Orientation is IMU-to-world: it brings the reading back to the level one's world frame.
    from scipy.spatial.transform import Rotation

    np.testing.assert_allclose(Rotation.from_quat(turned.orientation).apply(turned.accel),
                               Rotation.from_quat(level.orientation).apply(level.accel),
                               atol=1e-12)


def test_mount_rotation_literal_cases_at_rest():
    r = _static_response(0.0, 0.0)
    nose_down, _ = synthesize_imu(r, mount=ImuMount(rpy=(0, math.pi / 2, 0)))
    np.testing.assert_allclose(nose_down.accel[0], [-G, 0, 0], atol=1e-12)  # x points down
    rolled, _ = synthesize_imu(r, mount=ImuMount(rpy=(math.pi / 2, 0, 0)))
    np.testing.assert_allclose(rolled.accel[0], [0, G, 0], atol=1e-12)  # y points up


def test_orientation_at_rest_consistent_with_accel():
    r = _static_response(0.05, -0.03)
    for mount in (ImuMount(), ImuMount(position=(0.5, 0.2, 0.3), rpy=(0.2, -0.1, 0.7))):
        imu, _ = synthesize_imu(r, rate=10.0, mount=mount, with_orientation=True)
        from scipy.spatial.transform import Rotation

        world = Rotation.from_quat(imu.orientation).apply(imu.accel)
        np.testing.assert_allclose(world, np.tile([0, 0, G], (len(imu), 1)), atol=1e-9)
        np.testing.assert_allclose(np.linalg.norm(imu.orientation, axis=1), 1, rtol=1e-14)
    imu, _ = synthesize_imu(r, rate=10.0)
    assert imu.orientation is None


# -- noise, bias, jitter, drops ---------------------------------------------------------
@pytest.fixture(scope="module")
def long_response():
    return simulate(VehicleParams(), ParabolicBump(), duration=20.0, rate=200.0)


def test_noise_and_bias_statistics(long_response):
    noise = ImuNoise(accel_std=0.05, gyro_std=0.004, accel_bias=(0.1, -0.2, 0.3),
                     gyro_bias=(0.001, -0.002, 0.003))
    imu, truth = synthesize_imu(long_response, rate=200.0, noise=noise, seed=7)
    n = len(imu)
    assert n == 4001
    for meas, true, std, bias in ((imu.accel, truth.accel, 0.05, noise.accel_bias),
                                  (imu.gyro, truth.gyro, 0.004, noise.gyro_bias)):
        e = meas - true
        np.testing.assert_allclose(e.mean(axis=0), bias, atol=4 * std / math.sqrt(n))
        np.testing.assert_allclose(e.std(axis=0), std, rtol=0.05)
        assert abs(np.corrcoef(e[:, 0], e[:, 1])[0, 1]) < 4 / math.sqrt(n)  # independent axes


def test_jitter_and_drops_statistics(long_response):
    rate = 100.0
    jit, _ = synthesize_imu(long_response, rate=rate, noise=ImuNoise(jitter_std=0.002), seed=3)
    nominal = np.arange(len(jit)) / rate
    dev = jit.t - nominal
    assert abs(dev[1:-1].std() - 0.002) < 0.1 * 0.002  # clipped ends excluded
    assert np.all(np.diff(jit.t) >= 0)
    p = 0.2
    dropped, _ = synthesize_imu(long_response, rate=rate, noise=ImuNoise(drop_probability=p),
                                seed=4)
    total = int(round(20.0 * rate)) + 1
    kept = len(dropped) / total
    assert abs(kept - (1 - p)) < 4 * math.sqrt(p * (1 - p) / total)
    assert set(np.round(dropped.t * rate).astype(int)) <= set(range(total))


def test_seeded_reproducibility(long_response):
    kw = dict(rate=50.0, noise=ImuNoise(accel_std=0.1, gyro_std=0.01, jitter_std=0.003,
                                        drop_probability=0.1))
    a, _ = synthesize_imu(long_response, seed=11, **kw)
    b, _ = synthesize_imu(long_response, seed=11, **kw)
    c, _ = synthesize_imu(long_response, seed=12, **kw)
    np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_array_equal(a.accel, b.accel)
    np.testing.assert_array_equal(a.gyro, b.gyro)
    assert len(a) != len(c) or np.any(a.accel != c.accel)


def test_default_phone_rate_is_10_hz(long_response):
    imu, truth = synthesize_imu(long_response)
    np.testing.assert_allclose(np.diff(imu.t), 0.1, rtol=1e-9)
    assert imu.rate == pytest.approx(10.0)
    np.testing.assert_allclose(truth.pitch, np.interp(imu.t, long_response.t,
                                                      long_response.pitch[0]), atol=1e-15)


@pytest.mark.parametrize("make, match", [
    (lambda: ImuNoise(accel_std=-1.0), "accel_std"),
    (lambda: ImuNoise(jitter_std=float("nan")), "jitter_std"),
    (lambda: ImuNoise(drop_probability=1.0), "drop_probability"),
])
def test_bad_noise_settings_raise(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_bad_rate_and_batches_raise(long_response):
    with pytest.raises(ValueError, match="rate"):
        synthesize_imu(long_response, rate=0.0)
    batch = simulate(VehicleParams(kfs=np.array([9e4, 1.1e5])), duration=2.0)
    with pytest.raises(ValueError, match="single"):
        synthesize_imu(batch)
