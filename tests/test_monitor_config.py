"""The residual_monitor node's parameter schema, validation and status key-values, without ROS."""

from __future__ import annotations

import pytest

from halfcar.analysis.residual_monitor import OK, WARN, MonitorStatus
from halfcar.vehicle.params import VehicleParams
from halfcar_estimator import monitor_config as C


def test_defaults_validate_and_every_parameter_has_a_spec():
    v = C.validate({})
    assert v == C.defaults()
    assert v["candidate_effects"] == [] and v["mismatch_parameters"] == list(C.MISMATCH_DEFAULT)
    assert set(C.MODEL_PARAMS) <= set(v) and "input_topic" not in C.MODEL_PARAMS


@pytest.mark.parametrize("name, value, words", [
    ("speed", -1.0, "speed must be finite and > 0 m/s; got -1.0"),
    ("speed", "fast", "speed must be a number (m/s); got 'fast'"),
    ("window", 2, "window must be >= 3; got 2"),
    ("window", 20.0, "window must be an integer; got 20.0"),
    ("alpha", 1.5, "alpha must be in (0, 1); got 1.5"),
    ("accel_noise_std", 0.0, "accel_noise_std must be finite and > 0 m/s^2; got 0.0"),
    ("qos.reliability", "maybe", "qos.reliability must be one of reliable, best_effort"),
    ("candidate_effects", ["coulomb_friction", "warp_drive"],
     "candidate_effects: unknown effect 'warp_drive'; known: "),
    ("candidate_effects", "coulomb_friction", "candidate_effects must be a list of names"),
    ("mismatch_parameters", ["bf", "colour"], "mismatch_parameters: 'colour' is not a vehicle"),
    ("vehicle_yaml", "/nonexistent/car.yaml", "/nonexistent/car.yaml does not exist"),
    ("nonsense", 1.0, "unknown residual_monitor parameter"),
])
def test_bad_values_are_rejected_with_name_and_value(name, value, words):
    reason = C.check_update(C.defaults(), {name: value})
    assert reason is not None and words in reason, reason


def test_int_for_float_and_empty_list_forms_are_accepted():
    assert C.check_update(C.defaults(), {"speed": 2}) is None  # "-p speed:=2" is an int
    assert C.validate({"speed": 2})["speed"] == 2.0
    assert C.validate({"candidate_effects": [""]})["candidate_effects"] == []
    assert C.validate({"candidate_effects": None})["candidate_effects"] == []


def test_vehicle_yaml_is_read_and_its_errors_name_the_file(tmp_path):
    good = tmp_path / "car.yaml"
    good.write_text("vehicle:\n  bf: 4000.0\n")
    assert C.load_vehicle(str(good)) == VehicleParams(bf=4000.0)
    bad = tmp_path / "bad.yaml"
    bad.write_text("vehicle:\n  bf: 4000.0\n  wings: 2\n")
    reason = C.check_update(C.defaults(), {"vehicle_yaml": str(bad)})
    assert "wings" in reason and "bad.yaml" in reason
    zero = tmp_path / "zero.yaml"
    zero.write_text("bf: 0.0\n")
    assert "bf is 0" in C.check_update(C.defaults(), {"vehicle_yaml": str(zero)})


def test_a_calibrated_vehicle_yaml_brings_its_effects_into_the_model(tmp_path):
    """What halfcar lab writes (vehicle: + effects:) is the node's model: the effect found is
    in the base prediction, not a candidate again (it was dropped before)."""
    import numpy as np

    from halfcar.analysis.residual_monitor import predict_channels
    from halfcar.effects import get_effect
    from halfcar.io.scenario import write_vehicle_yaml
    from halfcar.roads.profiles import ParabolicBump

    eff = get_effect("coulomb_friction").replace(force_front=400.0, force_rear=400.0)
    car = write_vehicle_yaml(VehicleParams(bf=4000.0), tmp_path / "vehicle.yaml",
                             extra={"effects": [{"name": eff.name,
                                                 "values": {"force_front": 400.0,
                                                            "force_rear": 400.0}}]})
    values = {"vehicle_yaml": str(car), "candidate_effects": ["coulomb_friction",
                                                              "damper_asymmetry"],
              "prediction_rate": 200.0, "speed": 2.78}
    assert C.check_update(C.defaults(), values) is None
    mon = C.build_monitor(values)
    assert set(mon.signatures) == {"damper_asymmetry"}
    v = C.validate(values)
    road = ParabolicBump(height_m=v["bump_height"], width=v["bump_width"])
    with_eff = predict_channels(VehicleParams(bf=4000.0), road, v["speed"], effects=[eff],
                                rate=200.0)
    without = predict_channels(VehicleParams(bf=4000.0), road, v["speed"], rate=200.0)
    n = min(len(with_eff.tau), len(mon.prediction.tau))
    np.testing.assert_allclose(mon.prediction.channels["accel_z"][:n],
                               with_eff.channels["accel_z"][:n], atol=1e-9)
    assert np.max(np.abs(with_eff.channels["accel_z"][:n] - without.channels["accel_z"][:n])) > 0.05
    bad = tmp_path / "bad.yaml"
    bad.write_text("vehicle:\n  bf: 4000.0\neffects:\n  - name: no_such_effect\n")
    assert "no_such_effect" in C.check_update(C.defaults(), {"vehicle_yaml": str(bad)})


def test_status_values_carry_the_suspect_and_the_parameter_fit():
    class Mon:
        last_match = {"suspect": "coulomb_friction", "parameters": {"bf": -4.6, "br": 0.5}}

    warn = MonitorStatus(WARN, "model disagrees", 2.0, window_chi2=5.0,
                         suspected_effect="coulomb_friction",
                         effect_scores={"tire_damping": 3.0, "coulomb_friction": 90.0})
    kv = C.status_values(warn, Mon(), {"samples": 7}, parameter_step=0.1)
    assert kv["suspected_effect"] == "coulomb_friction"
    assert kv["effect_reduction"] == "coulomb_friction=90.0 tire_damping=3.0"
    assert kv["parameter_fit"] == "bf=-46% br=+5%"
    assert kv["samples"] == "7" and kv["bump_arrival_s"] == "2.000"
    ok = C.status_values(MonitorStatus(OK, "quiet", None), Mon(), {})
    assert ok["suspected_effect"] == "none" and ok["last_suspected_effect"] == "coulomb_friction"
    assert "parameter_fit" not in ok and ok["bump_arrival_s"] == ""
