"""``halfcar fit`` / ``compare`` on rosbag2 drives (written by halfcar.io.bag_read); bag errors."""

import json

import pytest
import yaml

from halfcar.cli import main
from halfcar.io.bag_write import truth_messages, write_bag, write_imu_bag
from halfcar.io.scenario import load_vehicle_yaml
from halfcar.sim.drive_recipe import DriveRecipe

TRUE = {"kfs": 100_000.0, "krs": 200_000.0, "bf": 5_000.0, "br": 5_000.0}
SCENARIO = {"vehicle": {"kfs": 80000, "krs": 240000, "bf": 4000, "br": 6500},
            "speed": 1.2694, "road": {"type": "bump"}, "imu": {"rate": 10, "topic": "/imu"}}


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    imu, truth = DriveRecipe(seed=4).simulate()
    return write_imu_bag(tmp_path_factory.mktemp("bags") / "drive", imu, truth=truth)


@pytest.fixture
def scenario(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(SCENARIO))
    return p


def test_fit_and_compare_from_a_bag(bag, scenario, tmp_path):
    out, js = tmp_path / "cal.yaml", tmp_path / "fit.json"
    assert main(["fit", str(bag), "--scenario", str(scenario), "-o", str(out),
                 "--json", str(js)]) == 0
    v = load_vehicle_yaml(out)
    se = {p["name"]: p["std_error"] for p in json.loads(js.read_text())["parameters"]}
    for k, truth in TRUE.items():
        assert abs(getattr(v, k) - truth) < 4 * se[k], (k, getattr(v, k), se[k])
    rep = tmp_path / "report"
    assert main(["compare", str(bag), "--scenario", str(scenario), "--vehicle", str(out),
                 "--out", str(rep)]) == 0
    d = json.loads((rep / "compare.json").read_text())
    assert d["whiteness"]["white"]  # the calibrated model leaves noise only
    assert d["sources"] == [str(bag)]


def test_fit_estimator_channels_from_a_bag(bag, scenario, tmp_path):
    js = tmp_path / "fit.json"
    assert main(["fit", str(bag), "--scenario", str(scenario), "--estimator",
                 "--json", str(js)]) == 0
    names = [p["name"] for p in json.loads(js.read_text())["parameters"]]
    assert "pitch_bias[0]" in names and "gyro_bias_y[0]" not in names


def test_bag_without_the_imu_topic(bag, scenario, tmp_path, capsys):
    _, truth = DriveRecipe(seed=1).simulate()
    only_truth = write_bag(tmp_path / "truth_only", truth_messages(truth))
    s = tmp_path / "any_topic.yaml"
    s.write_text(yaml.safe_dump({**SCENARIO, "imu": {"rate": 10}}))
    out = tmp_path / "cal.yaml"
    assert main(["fit", str(only_truth), "--scenario", str(s), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "truth_only" in err and "no sensor_msgs/msg/Imu topic" in err
    assert not out.exists()
    # the scenario names a topic the bag does not have
    assert main(["fit", str(bag), "--scenario", str(scenario), "--topic", "/phone/imu"]) == 2
    err = capsys.readouterr().err
    assert "/phone/imu not in the bag" in err and "/imu" in err


def test_drive_that_never_crosses_the_bump(tmp_path, scenario, capsys):
    from halfcar import ParabolicBump, VehicleParams
    from halfcar.calibration.alignment import simulate_drive as fit_drive
    from halfcar.sim.imu import PHONE_NOISE

    # the front tyre would meet the bump at 20 s: 8 s of recording never reach it
    imu = fit_drive(VehicleParams(), ParabolicBump(), 1.2694, noise=PHONE_NOISE, t_bump=20.0,
                    duration=8.0, seed=2)
    bag = write_imu_bag(tmp_path / "no_bump", imu)
    out = tmp_path / "cal.yaml"
    assert main(["fit", str(bag), "--scenario", str(scenario), "-o", str(out)]) == 2
    assert "never crosses the bump" in capsys.readouterr().err
    assert not out.exists()
