"""Scenario files: schema, defaults, clear errors, calibrated-vehicle YAML."""

import math

import pytest
import yaml

from halfcar.io.scenario import (
    ScenarioError,
    load_scenario,
    load_vehicle_yaml,
    scenario_from_dict,
    write_vehicle_yaml,
)
from halfcar.roads.profiles import ParabolicBump
from halfcar.vehicle.params import PARAM_NAMES, VehicleParams

FULL = {
    "vehicle": {"kfs": 90000.0, "bf": 4500},
    "speed": 1.3,
    "road": {"type": "bump", "height": 0.05, "width": 0.5},
    "imu": {"rate": 10, "topic": "/phone/imu",
            "mount": {"position": [0.3, 0.0, 0.2], "rpy_deg": [0, 2.0, 0]},
            "noise": {"accel_std": 0.03, "gyro_std": 0.003}},
    "fit": {"parameters": ["kfs", "krs"], "bounds": {"kfs": [50000, 200000]},
            "nuisance": ["t_bump", "gyro_bias"], "window": [0, 8], "max_evaluations": 50},
}


def write(tmp_path, data, name="s.yaml"):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data))
    return p


def test_full_scenario_loads_with_units_and_defaults_reported(tmp_path):
    s = load_scenario(write(tmp_path, FULL))
    assert s.vehicle.kfs == 90000.0 and s.vehicle.bf == 4500
    assert s.vehicle.krs == VehicleParams().krs  # Table 3 default
    assert set(s.vehicle_defaulted) == set(PARAM_NAMES) - {"kfs", "bf"}
    assert "Table 3 defaults used" in s.notes()[0] and "krs" in s.notes()[0]
    assert isinstance(s.road, ParabolicBump) and s.road.height_m == 0.05
    assert s.imu.mount_known and math.isclose(s.imu.mount.rpy[1], math.radians(2.0))
    assert s.imu.topic == "/phone/imu" and s.imu.noise.gyro_std == 0.003
    assert s.fit.parameters == ("kfs", "krs") and s.fit.bounds["kfs"] == (50000, 200000)
    assert s.fit.window == (0, 8) and s.fit.max_evaluations == 50


def test_round_trip_through_to_dict(tmp_path):
    s = load_scenario(write(tmp_path, FULL))
    s2 = scenario_from_dict(s.to_dict())
    assert s2.vehicle == s.vehicle and s2.road == s.road and s2.fit == s.fit
    assert s2.imu.mount.position == s.imu.mount.position
    assert all(math.isclose(a, b) for a, b in zip(s2.imu.mount.rpy, s.imu.mount.rpy,
                                                  strict=True))


@pytest.mark.parametrize("mutate, key", [
    (lambda d: d.update(spede=1.0), "spede"),
    (lambda d: d["vehicle"].update(kfz=1.0), "vehicle.kfz"),
    (lambda d: d["imu"]["mount"].update(yaw=1.0), "imu.mount.yaw"),
    (lambda d: d["fit"].update(paramters=["kfs"]), "fit.paramters"),
    (lambda d: d.pop("speed"), "speed"),
    (lambda d: d.pop("road"), "road"),
    (lambda d: d.update(speed="fast"), "speed"),
    (lambda d: d.update(speed=-1.0), "speed"),
    (lambda d: d["vehicle"].update(kfs="stiff"), "vehicle.kfs"),
    (lambda d: d["vehicle"].update(kfs=-5.0), "vehicle"),
    (lambda d: d["imu"]["mount"].update(position=[0, 0]), "imu.mount.position"),
    (lambda d: d["fit"].update(parameters=["kfs", "wheel_colour"]), "fit.parameters[1]"),
    (lambda d: d["fit"].update(parameters=["tire_damping.c"]), "fit.parameters[0]"),
    (lambda d: d["fit"]["bounds"].update(br=[1, 2]), "fit.bounds.br"),
    (lambda d: d["fit"]["bounds"].update(kfs=[2, 1]), "fit.bounds.kfs"),
    (lambda d: d["fit"].update(nuisance=["t_bump", "temperature"]), "fit.nuisance[1]"),
    (lambda d: d["fit"].update(channels=["accel_z", "pitch"]), "fit.channels"),
    (lambda d: d["fit"].update(max_evaluations=0), "fit.max_evaluations"),
    (lambda d: d["road"].update(height="high"), "road.height"),
    (lambda d: d.update(effects=[{"values": {"c": 1.0}}]), "effects[0].name"),
    (lambda d: d.update(effect_files=["no_such_file.py"]), "effect_files[0]"),
])
def test_bad_scenarios_name_the_file_and_the_key(tmp_path, mutate, key):
    import copy

    d = copy.deepcopy(FULL)
    mutate(d)
    path = write(tmp_path, d)
    with pytest.raises(ScenarioError) as exc:
        load_scenario(path)
    msg = str(exc.value)
    assert str(path) in msg and key in msg, msg


def test_missing_file_and_invalid_yaml(tmp_path):
    with pytest.raises(ScenarioError, match="not found"):
        load_scenario(tmp_path / "nope.yaml")
    p = tmp_path / "bad.yaml"
    p.write_text("speed: [1, 2\n")
    with pytest.raises(ScenarioError, match="not valid YAML"):
        load_scenario(p)


def test_calibrated_vehicle_yaml_has_all_names_and_is_never_overwritten(tmp_path):
    v = VehicleParams(kfs=123456.0, br=4321.0)
    p = write_vehicle_yaml(v, tmp_path / "cal.yaml", header="test")
    data = yaml.safe_load(p.read_text())
    assert list(data["vehicle"]) == list(PARAM_NAMES)
    # the simulator's loader and ours read the same vehicle back
    assert VehicleParams.from_dict(data["vehicle"]) == v == load_vehicle_yaml(p)
    before = p.read_text()
    with pytest.raises(FileExistsError, match="--force"):
        write_vehicle_yaml(VehicleParams(), p)
    assert p.read_text() == before
    write_vehicle_yaml(VehicleParams(), p, force=True)
    assert load_vehicle_yaml(p) == VehicleParams()


def test_calibrated_yaml_with_effects_is_read_by_the_doe_and_by_compare(tmp_path):
    from halfcar.doe.vehicle import load_vehicle
    from halfcar.io.scenario import load_calibrated_effects

    v = VehicleParams(kfs=111111.0)
    p = write_vehicle_yaml(v, tmp_path / "cal.yaml", extra={
        "effects": [{"name": "coulomb_friction", "values": {"force_front": 80.0}}]})
    doe_vehicle, given = load_vehicle(p)
    assert doe_vehicle == v and set(given) == set(PARAM_NAMES)
    assert load_calibrated_effects(p) == {"coulomb_friction": {"force_front": 80.0}}


def test_numbers_written_1e6_are_numbers(tmp_path):
    """YAML 1.1 reads ``1e6`` (no dot) as a string; a scenario means the number."""
    from halfcar.io.scenario import load_scenario

    p = tmp_path / "s.yaml"
    p.write_text("vehicle: {kft: 1e6, kfs: 6.6E+4}\nspeed: 1.27\nroad: {type: bump}\n")
    s = load_scenario(p)
    assert s.vehicle.kft == 1e6 and s.vehicle.kfs == 66000.0
    p.write_text("vehicle: {kft: lots}\nspeed: 1.27\nroad: {type: bump}\n")
    with pytest.raises(ScenarioError, match=r"vehicle.kft.*'lots'"):
        load_scenario(p)


def test_bytes_that_are_not_text_name_the_file(tmp_path):
    from halfcar.io.scenario import load_scenario

    p = tmp_path / "s.yaml"
    p.write_bytes(b"speed: 1.27\n\xff\xfe\x00road: x\n")
    with pytest.raises(ScenarioError, match=r"s\.yaml: not UTF-8"):
        load_scenario(p)


def test_effect_files_without_effects_are_said_not_ignored(tmp_path):
    from halfcar.io.scenario import load_scenario

    (tmp_path / "mine.py").write_text("# no effects here\n")
    p = tmp_path / "s.yaml"
    p.write_text("speed: 1.27\nroad: {type: bump}\neffect_files: [mine.py]\n")
    s = load_scenario(p)
    assert any("effect_files given without effects" in n for n in s.notes())
