"""The simulator's parameter schema, drive plan and pacing, without ROS."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from halfcar import ParabolicBump, VehicleParams, simulate
from halfcar.roads.profiles import ISO8608Road, Sine, Step
from halfcar.vehicle.params import PARAM_NAMES
from halfcar_sim import config as C
from halfcar_sim.plan import Pacer, Schedule, compute_drive, split_ns, stamp_ns

ROOT = Path(__file__).resolve().parents[1]
YAML = ROOT / "src" / "halfcar_sim" / "config" / "simulator.yaml"


def test_pure_modules_do_not_import_rclpy():
    code = ("import sys, halfcar_sim.config, halfcar_sim.plan; "
            "sys.exit(1 if 'rclpy' in sys.modules else 0)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_schema_covers_every_vehicle_parameter_with_table3_defaults():
    names = [s.name for s in C.SPECS]
    assert len(names) == len(set(names))
    assert [n for n in names if n in PARAM_NAMES] == list(PARAM_NAMES)
    cfg = C.build_config({})
    assert cfg.params == VehicleParams()
    assert cfg.road == ParabolicBump()
    assert cfg.duration is None


@pytest.mark.parametrize("name, value, reason", [
    ("m1", -1.0, "m1 must be finite and > 0 kg; got -1.0"),
    ("m1", -1, "m1 must be finite and > 0 kg; got -1.0"),
    ("I3", float("nan"), "I3 must be finite and > 0 kg m^2; got nan"),
    ("bf", -5.0, "bf must be finite and >= 0 N s/m; got -5.0"),
    ("speed", "fast", "speed must be a number (m/s); got 'fast'"),
    ("speed", True, "speed must be a number (m/s); got True"),
    ("road.type", "ramp", "road.type must be one of bump, step, sine, iso8608; got 'ramp'"),
    ("noise.drop_probability", 1.0, "noise.drop_probability must be in [0, 1); got 1.0"),
    ("qos.depth", 0, "qos.depth must be >= 1; got 0"),
    ("qos.depth", 2.0, "qos.depth must be an integer; got 2.0"),
    ("repeat", 1, "repeat must be true or false; got 1"),
    ("imu.frame_id", " ", "imu.frame_id must not be empty; got ' '"),
    ("nope", 1.0, "unknown simulator parameter"),
])
def test_bad_values_are_rejected_with_name_rule_and_value(name, value, reason):
    got = C.check_update(C.defaults(), {name: value})
    assert got is not None and reason in got


def test_integers_are_accepted_for_doubles_and_kept_as_floats():
    cfg = C.build_config({"speed": 2, "imu.rate": 100})
    assert cfg["speed"] == 2.0 and isinstance(cfg["speed"], float)
    assert C.check_update(C.defaults(), {"speed": 2}) is None


def test_the_road_follows_road_type_and_its_own_fields():
    v = {"road.bump.height": 0.07, "road.step.height": 0.2, "road.sine.wavelength": 3.0,
         "road.iso8608.class": "E", "road.iso8608.seed": 4}
    assert C.build_config({**v}).road == ParabolicBump(height_m=0.07)
    assert C.build_config({**v, "road.type": "step"}).road == Step(height_m=0.2)
    assert C.build_config({**v, "road.type": "sine"}).road == Sine(wavelength=3.0)
    iso = C.build_config({**v, "road.type": "iso8608"}).road
    assert isinstance(iso, ISO8608Road) and iso.road_class == "E" and iso.seed == 4
    # Fields of a road that is not selected are still validated.
    assert "road.sine.wavelength" in C.check_update(C.defaults(), {"road.sine.wavelength": 0.0})


def test_mount_and_noise_come_from_their_parameters():
    cfg = C.build_config({"imu.x": 0.3, "imu.z": -0.2, "imu.yaw": 0.5, "noise.gyro_std": 0.01,
                          "noise.accel_bias.y": 0.1, "noise.jitter_std": 0.002})
    assert cfg.mount.position == (0.3, 0.0, -0.2) and cfg.mount.rpy == (0.0, 0.0, 0.5)
    assert cfg.noise.gyro_std == 0.01 and cfg.noise.accel_bias == (0.0, 0.1, 0.0)
    assert cfg.noise.jitter_std == 0.002


def test_only_drive_changes_need_a_new_simulation():
    old = C.defaults()
    assert not C.restart_needed(old, {**old, "rate_factor": 3.0, "repeat": True})
    assert C.restart_needed(old, {**old, "kfs": 90000.0})
    assert C.restart_needed(old, {**old, "imu.frame_id": "x"})


def test_shipped_params_file_is_complete_and_valid():
    data = yaml.safe_load(YAML.read_text())["/**"]["ros__parameters"]
    assert set(data) == set(C.SPEC_BY_NAME)
    cfg = C.build_config(data)
    assert cfg.noise.accel_std > 0  # the file ships the phone's noise
    for name, value in data.items():  # same kind as declared (a ROS type mismatch would fail)
        kind = C.SPEC_BY_NAME[name].kind
        assert isinstance(value, kind) and not (kind is not bool and isinstance(value, bool))


def test_docs_list_every_parameter():
    doc = (ROOT / "docs" / "ros.md").read_text()
    missing = [s.name for s in C.SPECS if f"`{s.name}`" not in doc]
    assert not missing


# -- the drive -------------------------------------------------------------------------------

def test_drive_samples_the_core_at_the_imu_times():
    cfg = C.build_config({"imu.rate": 50.0, "speed": 2.0})
    d = compute_drive(cfg)
    r = simulate(VehicleParams(), ParabolicBump(), 2.0)
    n_nominal = int(math.floor(r.t[-1] * 50.0 + 1e-9)) + 1
    assert len(d) == n_nominal and d.period == pytest.approx(n_nominal / 50.0)
    np.testing.assert_allclose(d.t, np.arange(n_nominal) / 50.0, atol=1e-12)
    np.testing.assert_allclose(d.pitch, np.interp(d.t, r.t, r.pitch[0]), atol=1e-15)
    # Travel rate is the time derivative of travel: compare with a finite difference
    # of the fine-grid travel (an independent computation).
    tr = r.travel[0]
    fd = np.gradient(tr, r.t, axis=0)
    for k in range(2):
        ref = np.interp(d.t, r.t, fd[:, k])
        assert np.max(np.abs(d.travel_rate[:, k] - ref)) < 2e-3 * np.max(np.abs(ref))
    # Pitch acceleration is the derivative of the pitch rate.
    fd = np.interp(d.t, r.t, np.gradient(r.pitch_rate[0], r.t))
    assert np.max(np.abs(d.pitch_acceleration - fd)) < 1e-2 * np.max(np.abs(fd))
    assert d.orientation is None
    np.testing.assert_array_equal(d.accel_cov, np.zeros(9))


def test_drive_covariances_and_drops():
    cfg = C.build_config({"noise.accel_std": 0.1, "noise.gyro_std": 0.02,
                          "noise.drop_probability": 0.3, "imu.rate": 100.0})
    d = compute_drive(cfg)
    assert np.allclose(d.accel_cov.reshape(3, 3), np.diag([0.01] * 3))
    assert np.allclose(d.gyro_cov.reshape(3, 3), np.diag([0.0004] * 3))
    n_nominal = round(d.period * 100.0)
    assert 0.6 * n_nominal < len(d) < 0.8 * n_nominal  # 30 % dropped, binomial spread
    assert len(d) < n_nominal


def test_drive_without_samples_is_refused():
    with pytest.raises(ValueError, match="imu.rate"):
        # 0.5 s pass, sample every 100 s -> one sample at t=0 only; drop it and nothing is left.
        compute_drive(C.build_config({"duration": 0.5, "imu.rate": 0.01,
                                      "noise.drop_probability": 0.999999}))


# -- pacing and scheduling -------------------------------------------------------------------

def test_pacer_real_time_faster_and_as_fast_as_possible():
    p = Pacer(1.0, wall=100.0)
    assert p.sim_time(102.5) == pytest.approx(2.5)
    p.set_factor(4.0, wall=102.5, sim_position=2.4)
    assert p.sim_time(102.5) == pytest.approx(2.5)  # no jump
    assert p.sim_time(103.5) == pytest.approx(6.5)
    p.set_factor(0.0, wall=103.5, sim_position=6.4)
    assert p.sim_time(103.6) == math.inf
    p.set_factor(1.0, wall=200.0, sim_position=42.0)  # resumes where publishing got to
    assert p.sim_time(201.0) == pytest.approx(43.0)
    with pytest.raises(ValueError, match="rate_factor"):
        Pacer(-1.0, 0.0)


def _drive(n, rate=10.0):
    cfg = C.build_config({"duration": (n - 1) / rate, "imu.rate": rate})
    d = compute_drive(cfg)
    assert len(d) == n
    return d


def test_schedule_single_run_hands_out_each_sample_once_when_due():
    d = _drive(11)
    s = Schedule(d)
    assert [r.index for r in s.take(0.25, 100)] == [0, 1, 2]
    assert s.take(0.25, 100) == []
    assert [r.index for r in s.take(math.inf, 5)] == [3, 4, 5, 6, 7]  # chunk limit
    rest = s.take(math.inf, 100)
    assert [r.index for r in rest] == [8, 9, 10] and not s.take(math.inf, 100)
    assert s.finished and s.next_time() == math.inf


def test_schedule_repeats_with_increasing_times_and_swaps_drive_at_pass_boundary():
    d = _drive(5)
    s = Schedule(d, repeat=True)
    first = s.take(math.inf, 7)
    times = [r.sim_time for r in first]
    np.testing.assert_allclose(times, [0, .1, .2, .3, .4, .5, .6], atol=1e-12)
    assert [r.pass_index for r in first] == [0] * 5 + [1] * 2
    new = _drive(3)
    s.replace(new)
    rows = s.take(math.inf, 6)
    assert [r.drive is d for r in rows] == [True] * 3 + [False] * 3
    np.testing.assert_allclose([r.sim_time for r in rows], [.7, .8, .9, 1.0, 1.1, 1.2],
                               atol=1e-12)
    assert not s.finished


def test_schedule_replace_after_a_single_run_starts_a_new_pass():
    d = _drive(3)
    s = Schedule(d)
    s.take(math.inf, 10)
    assert s.finished
    s.replace(_drive(2))
    assert not s.finished
    rows = s.take(math.inf, 10)
    np.testing.assert_allclose([r.sim_time for r in rows], [0.3, 0.4], atol=1e-12)
    assert s.finished


def test_stamps_are_exact_integer_nanoseconds():
    assert stamp_ns(1_700_000_000_000_000_000, 0.1) == 1_700_000_000_100_000_000
    assert split_ns(1_700_000_000_123_456_789) == (1_700_000_000, 123_456_789)


def test_drive_rows_are_python_floats_in_rep103_signs():
    d = compute_drive(C.build_config({"imu.with_orientation": True}))
    rows = d.rows
    assert isinstance(rows["accel"][0][2], float)
    np.testing.assert_array_equal(rows["pitch"], -d.pitch)
    np.testing.assert_array_equal(rows["pitch_rate"], -d.pitch_rate)
    np.testing.assert_array_equal(rows["pitch_acceleration"], -d.pitch_acceleration)
    np.testing.assert_array_equal(rows["travel"], d.travel)
    np.testing.assert_array_equal(rows["orientation"], d.orientation)
