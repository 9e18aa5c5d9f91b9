"""The lever arm estimated from a drive's innovations (halfcar.estimation.lever_arm)."""

from __future__ import annotations

import numpy as np
from estimator_drives import make_drive, vehicle_of
from indep.effects import Effects

from halfcar.estimation import ModelFilterConfig, calibrate_mount
from halfcar.estimation.lever_arm import estimate_lever_arm


def test_a_known_lever_arm_is_recovered_from_the_bump():
    d = make_drive("lever", rate=10.0, seed=0, effects=Effects(sensor_x=0.6, sensor_z=0.3))
    cal = calibrate_mount(d.imu().slice(d.t < d.t_bump - 0.3), forward="x")
    e = estimate_lever_arm(d.imu(), vehicle_of(d.car), ModelFilterConfig(**cal.measured_noise()),
                           mount=cal.rotation)
    assert e.observable
    rx, _, rz = e.position
    assert abs(rx - 0.6) < 3 * e.std[0]  # within its stated doubt
    assert e.std[0] < 0.3  # and the bump shows it: far tighter than the 1.5 m search
    # z: found to a few cm (its stated doubt is too small: see the module's note)
    assert abs(rz - 0.3) < 0.08
    assert np.all(np.linalg.eigvalsh(e.covariance) > 0)
    assert "lever arm from the drive" in e.describe()


def _grid_values(u0, H):
    # J = 1/2 (u - u0)^T H (u - u0) + 7 on the 3 x 3 grid: a closed form the fit must return
    from halfcar.estimation.lever_arm import GRID

    u0, H = np.asarray(u0, float), np.asarray(H, float)
    return [0.5 * (np.array(p) - u0) @ H @ (np.array(p) - u0) + 7.0 for p in GRID]


def test_the_quadratic_step_recovers_a_closed_form_minimum_and_its_curvature():
    from halfcar.estimation.lever_arm import quadratic_minimum

    H = np.array([[4.0, 1.0], [1.0, 2.0]])
    u, Hi = quadratic_minimum(_grid_values((0.3, -0.6), H))
    np.testing.assert_allclose(u, (0.3, -0.6), atol=1e-12)
    np.testing.assert_allclose(Hi, np.linalg.inv(H), atol=1e-12)


def test_a_minimum_beyond_the_grid_or_a_saddle_is_not_observable():
    from halfcar.estimation.lever_arm import quadratic_minimum

    # the quadratic's minimum 2.5 half-widths out: extrapolated, not estimated
    assert quadratic_minimum(_grid_values((2.5, 0.0), np.eye(2))) is None
    # a saddle: no minimum at all
    assert quadratic_minimum(_grid_values((0.0, 0.0), np.diag([1.0, -1.0]))) is None
