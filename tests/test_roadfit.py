"""Unknown bump shape: height, length and family fitted on drives halfcar did not make.

The drives come from the independent generator (tests/indep: its own car in absolute
coordinates, DOP853, its own phone chain) over roads written apart (tests/roadgen.py), through
a real rosbag2 and the project's bag reader. The scenario knows only ``road: {type: unknown}``
with a 5 cm x 0.5 m first guess.
"""

import numpy as np
import pytest
from indep import CHAINS, Car, Effects, integrate, measure
from indep.writer import write_bag
from roadgen import ParabolaBump, TableHump

from halfcar.calibration.fit import calibrate, fit_road_shape
from halfcar.calibration.measured_drive import drive_from_imu
from halfcar.io.bag_read import read_imu
from halfcar.roads.profiles import FAMILIES, RoadModel, UnknownRoad, road_from_dict
from halfcar.vehicle.params import VehicleParams

SPEED = 5.0
#: the scenario's vehicle: 10 % off the truth on the two fitted parameters
START = VehicleParams().replace(kfs=110_000.0, bf=4_500.0)
GUESS = UnknownRoad(height_m=0.05, length=0.5, start=5.0)


def _bag(tmp_path_factory, road, name):
    return write_drive_bag(tmp_path_factory.mktemp(name) / "bag", road)


def write_drive_bag(path, road):
    """The independent generator's 100 Hz phone drive over ``road``, written to ``path``."""
    m = integrate(Car(), Effects(), road, speed=SPEED, t_bump=1.5, duration=5.0, rtol=1e-9,
                  atol=1e-11)
    s = measure(m, Effects(), CHAINS["phone100_lpf40"], seed=3)
    return write_bag(path, s)


#: The parabolic bump of the ``fit`` command's case.
CLI_BUMP = ParabolaBump(height=0.04, width=0.4)
#: The phone's chain as the ``fit`` case's scenario states it: ``known`` names the drive's
#: 2nd-order 40 Hz low-pass (``imu.sensor``); ``unknown`` leaves it out, so the cutoff is
#: fitted as a nuisance with every family (~4x the CPU: the ramp and pothole families run to
#: their whole budget). The suite runs :data:`SUITE_CLI_CHAINS`; bench/bench_hidden_suite.py
#: runs the other through the same :func:`check_fit_cli_unknown_road` (``make bench``).
CLI_CHAINS = {"known": {"cutoff_hz": 40.0, "order": 2}, "unknown": None}
SUITE_CLI_CHAINS = ("known",)


def _drive(tmp_path_factory, road, name):
    return drive_from_imu(read_imu(_bag(tmp_path_factory, road, name)), SPEED, name=name)


@pytest.fixture(scope="module")
def hump_drive(tmp_path_factory):
    return _drive(tmp_path_factory, TableHump(height=0.06, length=0.6, ramp=0.15), "hump")


@pytest.fixture(scope="module")
def bump_drive_bag(tmp_path_factory):
    return _bag(tmp_path_factory, CLI_BUMP, "bump")


@pytest.fixture(scope="module")
def bump_drive(bump_drive_bag):
    return drive_from_imu(read_imu(bump_drive_bag), SPEED, name="bump")


def test_unknown_road_in_a_scenario_dict_is_a_first_guess():
    r = road_from_dict({"type": "unknown", "height": 0.06, "length": 0.7, "start": 3.0})
    assert isinstance(r, UnknownRoad)
    assert r.to_dict() == {"type": "unknown", "height": 0.06, "length": 0.7, "start": 3.0}
    # tools that take the road as given see the guess as the parabolic bump
    assert r.features == [(3.0, 3.7)]
    assert r(3.35) == pytest.approx(0.06)
    with pytest.raises(ValueError, match="length"):
        road_from_dict({"type": "unknown", "length": -1})


def test_every_family_builds_the_road_of_its_parameters():
    for fam in FAMILIES:
        m = RoadModel(fam, start=2.0, x0={"height": 0.05, "length": 0.8, "ramp": 0.25})
        r = m.road
        assert r.features[0][0] == pytest.approx(2.0)
        peak = np.max(np.abs(r(np.linspace(1.0, 4.0, 30001))))
        assert peak == pytest.approx(0.05, rel=1e-3), fam
        if "length" in m.names and fam != "ramp":
            assert r.features[0][1] == pytest.approx(2.8), fam
    hump = RoadModel("hump", 0.0, {"height": 0.06, "length": 0.6, "ramp": 0.25}).road
    assert (hump.ramp, hump.plateau) == pytest.approx((0.15, 0.3))
    with pytest.raises(ValueError, match="family"):
        RoadModel("speedbump")


def test_a_flat_hump_is_named_and_sized(hump_drive):
    res = calibrate(hump_drive, START, GUESS, ["kfs", "bf"])
    shape = res.road_shape
    assert shape.family == "hump"
    rows = {r["family"]: r for r in shape.table}
    # every family was tried and reported (or said why not)
    assert set(rows) == set(FAMILIES)
    assert rows["bump"]["delta_bic"] > 100  # the parabola of the same size is far worse
    est = res.estimates
    assert est["road.height"] == pytest.approx(0.06, rel=0.03)
    assert est["road.length"] == pytest.approx(0.6, rel=0.05)
    assert est["road.ramp"] * est["road.length"] == pytest.approx(0.15, rel=0.15)
    assert est["kfs"] == pytest.approx(100_000, rel=0.03)
    assert est["bf"] == pytest.approx(5_000, rel=0.05)
    assert res.s2 < 1.5  # the fitted road explains the data down to the noise
    d = res.to_dict()
    assert d["road"]["type"] == "hump" and d["road_shape"]["family"] == "hump"
    # the calibrated experiment predicts with the fitted road, not the guess
    from halfcar.loop.experiment import Experiment

    assert Experiment(hump_drive, START, GUESS).calibrated(res).road is res.road


def test_a_parabolic_bump_is_still_named_parabolic(bump_drive):
    shape = fit_road_shape(bump_drive, START, GUESS, ["kfs", "bf"],
                           families=["bump", "hump", "cushion"])
    assert shape.family == "bump"
    assert shape.best.estimates["road.height"] == pytest.approx(0.04, rel=0.03)
    assert shape.best.estimates["road.length"] == pytest.approx(0.4, rel=0.05)
    assert all(r["delta_bic"] > 10 for r in shape.table if r["family"] != "bump")
    # the fitted road is what predictions use
    pred = shape.best.predictions()[0]["accel_z"]
    assert np.sqrt(np.mean((pred - bump_drive.channels["accel_z"]) ** 2)) < 0.05


@pytest.mark.parametrize("chain", SUITE_CLI_CHAINS)
def test_halfcar_fit_with_an_unknown_road_in_the_scenario(chain, tmp_path, bump_drive_bag):
    """The user's path: `road: {type: unknown}` in the scenario, `halfcar fit --json`."""
    check_fit_cli_unknown_road(chain, bump_drive_bag, tmp_path)


def check_fit_cli_unknown_road(chain: str, bag, tmp_path) -> None:
    """``halfcar fit`` of the parabolic bump's ``bag`` with ``road: {type: unknown}`` and the
    phone chain of :data:`CLI_CHAINS` ``[chain]`` names the bump, sizes it and lists every
    family."""
    import json

    import yaml

    from halfcar.cli import main

    scenario = {
        "speed": SPEED, "vehicle": {"kfs": 110_000.0, "bf": 4_500.0},
        "road": {"type": "unknown", "height": 0.05, "length": 0.5, "start": 5.0},
        "fit": {"parameters": ["kfs"]}}
    if CLI_CHAINS[chain] is not None:
        scenario["imu"] = {"sensor": dict(CLI_CHAINS[chain])}
    sc = tmp_path / "s.yaml"
    sc.write_text(yaml.safe_dump(scenario))
    out = tmp_path / "fit.json"
    assert main(["fit", str(bag), "--scenario", str(sc), "--json", str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["road_shape"]["family"] == "bump"
    assert d["road"]["type"] == "bump"
    assert d["road"]["height"] == pytest.approx(0.04, rel=0.05)
    assert d["road"]["width"] == pytest.approx(0.4, rel=0.05)
    fams = {r["family"] for r in d["road_shape"]["families"]}
    assert fams == set(FAMILIES)
    # the cutoff is fitted only when the scenario does not state the chain
    assert ("sensor_cutoff" in d["nuisance"][0]) == (CLI_CHAINS[chain] is None), d["nuisance"]
