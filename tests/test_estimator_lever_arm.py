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
