"""Flat DOE settings (CLI options and node parameters) are validated with clear messages."""

import pytest

from halfcar.doe.settings import DEFAULTS, config_from_settings, parse_goal


def test_defaults_are_the_paper_procedure():
    cfg = config_from_settings({})
    assert list(cfg.factors) == ["kfs", "krs", "bf", "br"] and cfg.pct == 20.0
    assert cfg.design == "full" and cfg.levels == 3 and cfg.model == "quadratic"
    assert [g.response for g in cfg.goals] == ["peak_acceleration", "peak_pitch"]
    assert len(cfg.scenarios) == 1 and cfg.scenarios[0].speed == pytest.approx(4.57 / 3.6)


def test_every_road_at_every_speed():
    cfg = config_from_settings({"road": "bump, iso8608", "speeds_kmh": [10, 20, 30]})
    assert len(cfg.scenarios) == 6
    assert {s.road.to_dict()["type"] for s in cfg.scenarios} == {"bump", "iso8608"}


@pytest.mark.parametrize("change,match", [
    ({"levels": 1}, "levels"),
    ({"levels": 2}, "quadratic model needs at least 3 levels"),
    ({"factors": ["kfs", "nope"]}, "'nope'"),
    ({"speeds_kmh": [-3.0]}, "speeds_kmh"),
    ({"design": "bbd", "factors": ["kfs", "krs"]}, "Box-Behnken"),
    ({"rate": 100.0}, "rate"),
    ({"goals": ["wk_rms:hold"]}, "goal must be one of"),
    ({"goals": ["vdv:min:a"]}, "'a' is not a number"),
    ({"aggregate": "median"}, "aggregate"),
    ({"model": "linear", "design": "full", "levels": 2, "factors": ["kfs"]}, "runs"),
    ({"colour": "red"}, "unknown DOE setting"),
    ({"vehicle_yaml": "/nonexistent/v.yaml"}, "does not exist"),
])
def test_bad_settings_are_refused(change, match):
    with pytest.raises((ValueError, FileNotFoundError), match=match):
        config_from_settings(change)


def test_goal_spec_fields():
    g = parse_goal("peak_travel:target:0.01:0.02:0.05:2:3")
    assert (g.goal, g.lower, g.target, g.upper, g.weight, g.importance) == (
        "target", 0.01, 0.02, 0.05, 2.0, 3.0)
    g = parse_goal("wk_rms:min")
    assert g.target is None and g.upper is None  # from the observed range later
    assert set(DEFAULTS) >= {"factors", "goals", "vehicle_yaml"}
