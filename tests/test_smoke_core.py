"""The core imports without ROS and reproduces the paper's headline number."""

import subprocess
import sys

import numpy as np

from halfcar import VehicleParams, simulate


def test_core_never_imports_rclpy():
    code = ("import sys, halfcar, halfcar.cli, halfcar.sim.solver, halfcar.sim.imu; "
            "sys.exit(1 if 'rclpy' in sys.modules else 0)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_table3_peak_acceleration_at_default_speed_matches_table4():
    # The default speed was chosen so the Table 3 SUV gives Table 4's 4.2628 m/s^2.
    r = simulate(VehicleParams())
    assert abs(float(r.summary()["peak_acceleration"][0]) - 4.2628) < 5e-3
    assert np.degrees(float(r.summary()["peak_pitch"][0])) > 1.0


def test_a_closed_pipe_ends_the_command_quietly():
    # `halfcar simulate --csv /dev/stdout | head`: the reader leaves early; no traceback.
    code = "import sys; from halfcar.cli import main; sys.exit(main())"
    p = subprocess.Popen([sys.executable, "-c", code, "simulate", "--csv", "/dev/stdout",
                          "--rate", "5000"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.read(100)
    p.stdout.close()
    err = p.stderr.read().decode()
    assert p.wait(timeout=60) == 0, err
    assert "Traceback" not in err
