"""The bundled bags in bags/ are what bags/make_bags.py generates, and hold what they claim."""

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from halfcar.io import bag_read
from halfcar.sim.solver import DEFAULT_SPEED, simulate

BAGS = Path(__file__).resolve().parents[1] / "bags"


def _make_bags():
    spec = importlib.util.spec_from_file_location("make_bags", BAGS / "make_bags.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


MB = _make_bags()


@pytest.mark.parametrize("name", list(MB.all_recipes()))
def test_bundled_bag_matches_a_fresh_build(tmp_path, name):
    MB.build(name, tmp_path)
    shipped, fresh = BAGS / name, tmp_path / name
    a, b = bag_read.bag_info(shipped), bag_read.bag_info(fresh)
    assert [(t.name, t.msgtype, t.count) for t in a.topics] == \
        [(t.name, t.msgtype, t.count) for t in b.topics]
    assert a.storage == "sqlite3"
    ia, ib = bag_read.read_imu(shipped), bag_read.read_imu(fresh)
    np.testing.assert_array_equal(ia.meta["stamp_ns"], ib.meta["stamp_ns"])  # seeded jitter
    np.testing.assert_array_equal(ia.meta["bag_time_ns"], ib.meta["bag_time_ns"])
    # values to 1e-9 relative: bit-equal here, tolerant of another BLAS elsewhere
    for f in ("accel", "gyro"):
        np.testing.assert_allclose(getattr(ia, f), getattr(ib, f), rtol=1e-9, atol=1e-12)
    ta, tb = bag_read.read_truth(shipped), bag_read.read_truth(fresh)
    for f in ("pitch", "pitch_rate", "pitch_acceleration", "heave_velocity",
              "heave_acceleration", "travel", "travel_rate", "imu_acceleration"):
        np.testing.assert_allclose(getattr(ta, f), getattr(tb, f), rtol=1e-9, atol=1e-12)
    ca = pd.read_csv(BAGS / f"{name}.truth.csv")
    cb = pd.read_csv(tmp_path / f"{name}.truth.csv")
    assert list(ca.columns) == list(cb.columns)
    np.testing.assert_allclose(ca.to_numpy(), cb.to_numpy(), rtol=1e-9, atol=1e-12)
    assert (BAGS / f"{name}.scenario.yaml").read_text() == \
        (tmp_path / f"{name}.scenario.yaml").read_text()
    ja = json.loads((BAGS / f"{name}.json").read_text())
    jb = json.loads((tmp_path / f"{name}.json").read_text())
    assert ja["recipe"] == jb["recipe"] and ja["description"] == jb["description"]
    # the CSV beside the bag is the bag's truth
    np.testing.assert_allclose(ca["pitch_rep103_rad"], -ta.pitch, atol=1e-15)
    np.testing.assert_allclose(ca["t_s"], ta.t, atol=1e-9)


def test_bundled_bags_are_small_and_documented():
    size = sum(p.stat().st_size for p in BAGS.rglob("*") if p.is_file())
    assert size < 1_000_000, f"bags/ is {size} bytes"
    readme = (BAGS / "README.md").read_text()
    for name in MB.all_recipes():
        assert f"`{name}`" in readme


def test_default_speed_bag_is_the_paper_drive():
    imu = bag_read.read_imu(BAGS / "suv_bump_4p6kmh")
    truth = bag_read.read_truth(BAGS / "suv_bump_4p6kmh")
    assert imu.rate == pytest.approx(10.0, rel=0.02)
    # phone level at the CoG: at rest before the bump it reads +g on z
    before = imu.t < 0.4
    assert np.mean(imu.accel[before, 2]) == pytest.approx(9.81, abs=0.05)
    # its truth is the 1 kHz simulation at the phone times (stamps rounded to the ns: ~1e-8)
    r = simulate(speed=DEFAULT_SPEED)
    np.testing.assert_allclose(truth.heave_acceleration,
                               np.interp(truth.t, r.t, r.heave_acceleration[0]), atol=1e-6)
    # 10 Hz sampling misses the peak: the sampled peak is below the 1 kHz one
    assert abs(truth.heave_acceleration).max() <= float(r.summary()["peak_acceleration"][0])
    assert math.degrees(abs(truth.pitch).max()) > 0.5


@pytest.mark.parametrize("name", list(MB.all_recipes()))
def test_scenario_beside_each_bag_loads_and_knows_no_effect(name):
    from halfcar.io.scenario import load_scenario

    recipe, _ = MB.all_recipes()[name]
    sc = load_scenario(BAGS / f"{name}.scenario.yaml")
    assert sc.speed == pytest.approx(recipe.speed)
    np.testing.assert_allclose(sc.imu.mount.position, recipe.mount_position)
    np.testing.assert_allclose(np.degrees(sc.imu.mount.rpy), recipe.mount_rpy_deg, atol=1e-12)
    assert not sc.effects  # the user does not know the hidden effect


def test_effect_bag_carries_an_effect_well_above_the_phone_noise():
    from dataclasses import replace


    effect = [n for n, (r, _) in MB.all_recipes().items() if r.effects]
    if not effect:
        pytest.skip("halfcar.effects not installed")
    (name,) = effect
    recipe, _ = MB.all_recipes()[name]
    bag = bag_read.read_imu(BAGS / name)
    linear, _ = replace(recipe, effects=()).simulate()  # same seed: the same noise
    np.testing.assert_array_equal(bag.meta["stamp_ns"], np.rint(linear.t * 1e9))
    rms = np.sqrt(np.mean((bag.accel[:, 2] - linear.accel[:, 2]) ** 2))
    assert rms > 3 * 0.03, rms  # PHONE_NOISE accel_std is 0.03 m/s^2
    info = json.loads((BAGS / f"{name}.json").read_text())
    assert info["hidden_effects"] == [e.to_dict() for e in recipe.effects]
