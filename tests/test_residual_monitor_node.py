"""The residual_monitor node over DDS: a bag replayed with ``halfcar bag play`` into it.

One node process (its model takes a couple of seconds to build) hears three
10 Hz phone drives in turn, played from one rosbag2 written here from
:func:`halfcar.calibration.alignment.simulate_drive` with the phone's noise (gyro bias, jitter):
the model's own vehicle, the same vehicle with a hidden 300 N Coulomb friction
in both dampers, and one with half the model's damping. Each drive's stamps
start again at 0 (a phone log restarted), so the node must reset between them.
Expectations come from the physics, not from the node: noise-only residuals
have unit RMS; a hidden effect turns the status WARN and is named; a damping
mismatch is not an effect.
"""

from __future__ import annotations

import subprocess

import numpy as np
import pytest
from rosutil import BIN, TIMEOUT, Listener, NodeProcess, ros_env, stamp_ns

from halfcar import VehicleParams
from halfcar.calibration.alignment import simulate_drive
from halfcar.effects import get_effect
from halfcar.io import bag_format, bag_write
from halfcar.roads.profiles import ParabolicBump
from halfcar.sim.imu import PHONE_NOISE
from halfcar.sim.solver import DEFAULT_SPEED

rclpy = pytest.importorskip("rclpy")
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import Vector3Stamped  # noqa: E402

CANDIDATES = ["coulomb_friction", "damper_asymmetry", "tire_damping", "sensor_offset"]
PERIOD = 0.5  # diagnostics_period (s of message time)
DRIVES = ("same", "friction", "damping")
GAP_NS = 20_000_000_000  # bag time between the starts of the drives (each is 10 s long)


@pytest.fixture(scope="module")
def drives(tmp_path_factory):
    """One bag, three drives: the phone's log restarts its clock for each (stamps from 0)."""
    friction = get_effect("coulomb_friction", force_front=300.0, force_rear=300.0)
    cases = {"same": (VehicleParams(), ()), "friction": (VehicleParams(), (friction,)),
             "damping": (VehicleParams(bf=2500.0, br=2500.0), ())}
    stamps, records = {}, []
    for k, name in enumerate(DRIVES):
        vehicle, effects = cases[name]
        imu = simulate_drive(vehicle, ParabolicBump(), DEFAULT_SPEED, effects,
                             noise=PHONE_NOISE, seed=0)
        msgs = list(bag_write.imu_messages(imu))
        stamps[name] = np.array([s for s, _ in msgs])
        records += [("/imu", bag_format.IMU_TYPE, k * GAP_NS + s, m) for s, m in msgs]
    path = bag_write.write_bag(tmp_path_factory.mktemp("monitor") / "three_drives", records)
    return path, stamps


def _values(status) -> dict:
    return {kv.key: kv.value for kv in status.values}


def _split(residual, diags):
    """Per drive: its residuals (stamps restart) and statuses (by the node's reset count)."""
    res = {name: [] for name in DRIVES}
    k = 0
    for prev, m in zip([None] + residual[:-1], residual, strict=True):
        if prev is not None and stamp_ns(m) < stamp_ns(prev):
            k += 1
        res[DRIVES[k]].append(m)
    status = {name: [] for name in DRIVES}
    for m in diags:
        status[DRIVES[int(_values(m.status[0])["resets"])]].append(m.status[0])
    return {name: (res[name], status[name]) for name in DRIVES}


def _set_parameters(ls) -> dict:
    """Try one change at a time on the running node; name -> reason of refusal (None: taken)."""
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    client = AsyncParameterClient(ls.node, "residual_monitor")
    assert client.wait_for_services(timeout_sec=TIMEOUT)
    out = {}
    for name, value in [("window", 2), ("candidate_effects", ["warp_drive"]),
                        ("input_topic", "elsewhere"), ("alpha", 0.01)]:
        res = ls.wait_future(client.set_parameters([Parameter(name, value=value)])).results[0]
        out[name] = None if res.successful else res.reason
    return out


def test_replayed_drives_quiet_hidden_friction_named_damping_mismatch_not_an_effect(drives):
    bag, stamps = drives
    last = stamps[DRIVES[-1]][-1]
    params = {"candidate_effects": CANDIDATES, "diagnostics_period": PERIOD}
    with Listener() as ls:
        residual = ls.subscribe("residual", Vector3Stamped)
        diags = ls.subscribe("/diagnostics", DiagnosticArray)
        with NodeProcess(["residual_monitor"], params) as node:
            ls.wait_for_publishers("residual")
            ls.wait_for_publishers("/diagnostics")
            play = subprocess.Popen(
                [str(BIN / "halfcar"), "bag", "play", str(bag), "--rate", "inf",
                 "--wait-for-subscribers", "1", "--wait-timeout", str(TIMEOUT)],
                env=ros_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            try:
                # The last drive's last sample always gets its residual; /diagnostics is at
                # most PERIOD of message time behind it.
                ls.spin_until(lambda: diags and _values(diags[-1].status[0])["resets"] == "2"
                              and stamp_ns(diags[-1]) >= last - PERIOD * 1e9
                              and residual and stamp_ns(residual[-1]) == last,
                              what="the last drive's last residual and /diagnostics")
                out, err = play.communicate(timeout=TIMEOUT)
            except BaseException:
                play.kill()
                out, err = play.communicate()
                node.stop()
                raise AssertionError(f"replay: {out}{err}\n{node.output}") from None
            assert play.returncode == 0, err
            reasons = _set_parameters(ls)
            assert node.stop() == 0, node.output
    assert f"played {3 * len(stamps['same'])} messages" in out
    # Run-time changes are validated like the command line's; a valid one rebuilds the model.
    assert "window must be >= 3; got 2" in reasons["window"]
    assert "unknown effect 'warp_drive'" in reasons["candidate_effects"]
    assert reasons["input_topic"] is not None  # read-only: the subscription exists
    assert reasons["alpha"] is None and node.stderr.count("model ready") == 2, node.output
    assert "Traceback" not in node.stderr, node.output
    runs = _split(list(residual), list(diags))

    # 1. The model's own vehicle: quiet throughout, residual is unit white noise, and every
    # sample from the bump on has exactly one residual, at its own stamp, in order.
    res, status = runs["same"]
    stamps = stamps["same"]
    assert {s.level for s in status} == {DiagnosticStatus.OK}
    got = np.array([stamp_ns(m) for m in res])
    np.testing.assert_array_equal(got, stamps[-len(got):])
    arrival = float(_values(status[-1])["bump_arrival_s"])
    assert abs(arrival - 2.0) < 0.01  # simulate_drive puts the front tyre on the bump at 2 s
    assert got[0] * 1e-9 >= arrival - 0.15 and len(got) >= 75
    r = np.array([[m.vector.x, m.vector.z] for m in res])
    rms = np.sqrt(np.mean(r ** 2, axis=0))
    np.testing.assert_allclose(rms, 1.0, atol=0.2)  # gyro y, accel z in noise std
    lag1 = np.sum(r[1:] * r[:-1], axis=0) / np.sum(r ** 2, axis=0)
    assert np.all(np.abs(lag1) < 0.35)

    # 2. Hidden Coulomb friction (300 N per damper): the stamps went back, so the node reset;
    # it warns, the residual is far from noise, and the suspect is the friction.
    res, status = runs["friction"]
    assert _values(status[-1])["resets"] == "1"
    warn = [s for s in status if s.level == DiagnosticStatus.WARN]
    assert warn, [s.message for s in status]
    assert _values(warn[-1])["suspected_effect"] == "coulomb_friction", warn[-1].message
    assert _values(status[-1])["last_suspected_effect"] == "coulomb_friction"
    r = np.array([[m.vector.x, m.vector.z] for m in res])
    assert np.sqrt(np.mean(r[:, 1] ** 2)) > 3.0
    # Friction dissipates like extra damping: the mismatch fit moves the dampers up.
    fit = dict(kv.split("=") for kv in _values(warn[-1])["parameter_fit"].split())
    assert float(fit["bf"].rstrip("%")) > 0 and float(fit["br"].rstrip("%")) > 0

    # 3. Half the damping: loud, but a parameter mismatch for calibration, not an effect.
    res, status = runs["damping"]
    assert _values(status[-1])["resets"] == "2"
    warn = [s for s in status if s.level == DiagnosticStatus.WARN]
    assert warn and _values(warn[-1])["suspected_effect"] == "none", warn[-1].message
    assert "recalibrate" in warn[-1].message
    fit = dict(kv.split("=") for kv in _values(warn[-1])["parameter_fit"].split())
    assert float(fit["bf"].rstrip("%")) < -20 and float(fit["br"].rstrip("%")) < -20
    assert _values(status[-1])["rejected_samples"] == "0"


def test_bad_parameter_is_refused_with_its_name():
    # Checked when declared, before the model is built (all rules: test_monitor_config.py).
    with NodeProcess(["residual_monitor"], {"candidate_effects": ["warp_drive"]}) as node:
        assert node.wait() == 2, node.output
    assert "unknown effect 'warp_drive'" in node.stderr, node.output
    assert "Traceback" not in node.stderr, node.output
