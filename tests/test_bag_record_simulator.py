"""``halfcar bag record`` of the running simulator node gives the same drive as --from-sim."""

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from halfcar.io import bag_read
from halfcar.sim.drive_recipe import DriveRecipe

pytestmark = pytest.mark.skipif(importlib.util.find_spec("halfcar_sim.simulator_node") is None,
                                reason="needs the simulator node (halfcar_sim.simulator_node)")
BIN = Path(sys.executable).parent
TIMEOUT = 120.0


def test_recording_the_node_matches_the_in_process_drive(tmp_path):
    imu0, truth0 = DriveRecipe(noise="none", seed=0).simulate()
    n = len(imu0)
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    rec = subprocess.Popen([str(BIN / "halfcar"), "bag", "record", "-o", str(tmp_path / "rec"),
                            "--count", str(5 * n), "--wait-timeout", str(TIMEOUT)],
                           env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    sim = subprocess.Popen([sys.executable, "-m", "halfcar_sim.simulator_node", "--ros-args",
                            "-p", "rate_factor:=0.0", "-p", "wait_for_subscribers:=1",
                            "-p", "stamp_origin:=zero"],
                           env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        out, err = rec.communicate(timeout=TIMEOUT)
        assert rec.returncode == 0, err
    finally:
        sim.kill() if sim.poll() is None else None
        sim.communicate(timeout=30)
    info = {t.name: t.count for t in bag_read.bag_info(tmp_path / "rec").topics}
    assert info == {"/imu": n, "/truth/pitch": n, "/truth/twist": n,
                    "/truth/vertical_acceleration": n, "/truth/travel": n}
    imu, truth = bag_read.read_imu(tmp_path / "rec"), bag_read.read_truth(tmp_path / "rec")
    np.testing.assert_allclose(imu.t, imu0.t, atol=1e-9)
    np.testing.assert_allclose(imu.accel, imu0.accel, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(imu.gyro, imu0.gyro, rtol=1e-9, atol=1e-12)
    assert truth.imu_acceleration is None  # the node does not publish it
    for f in ("pitch", "pitch_rate", "pitch_acceleration", "heave_velocity",
              "heave_acceleration", "travel", "travel_rate"):
        np.testing.assert_allclose(getattr(truth, f), getattr(truth0, f), rtol=1e-6,
                                   atol=1e-9, err_msg=f)
