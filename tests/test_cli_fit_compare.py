"""``halfcar fit`` / ``halfcar compare`` end to end on a simulated drive; user errors."""

import json

import pytest
import yaml

from halfcar.cli import main
from halfcar.io.scenario import load_vehicle_yaml

SCENARIO = {
    "vehicle": {"kfs": 80000, "krs": 240000, "bf": 4000, "br": 6500},
    "speed": 1.2694,
    "road": {"type": "bump", "height": 0.04, "width": 0.40},
    "imu": {"rate": 10},
}
TRUE = ["--sim-set", "kfs=100000", "--sim-set", "krs=200000", "--sim-set", "bf=5000",
        "--sim-set", "br=5000"]


@pytest.fixture
def scenario(tmp_path):
    p = tmp_path / "drive.yaml"
    p.write_text(yaml.safe_dump(SCENARIO))
    return p


def test_fit_writes_calibrated_vehicle_and_json_and_never_overwrites(scenario, tmp_path, capsys):
    out, js = tmp_path / "cal.yaml", tmp_path / "fit.json"
    rc = main(["fit", "--sim", "--scenario", str(scenario), *TRUE, "-o", str(out),
               "--json", str(js)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "Table 3 defaults used" in text and "std error" in text
    v = load_vehicle_yaml(out)
    d = json.loads(js.read_text())
    se = {p["name"]: p["std_error"] for p in d["parameters"]}
    for name, truth in {"kfs": 1e5, "krs": 2e5, "bf": 5e3, "br": 5e3}.items():
        assert abs(getattr(v, name) - truth) < 4 * se[name]
    assert v.I3 == 5000.0  # not fitted: the scenario's (Table 3) value
    before = out.read_text()
    rc = main(["fit", "--sim", "--scenario", str(scenario), "-o", str(out)])
    assert rc == 2 and "exists" in capsys.readouterr().err
    assert out.read_text() == before


def test_fit_refuses_to_write_over_its_scenario_even_with_force(scenario, capsys):
    before = scenario.read_text()
    rc = main(["fit", "--sim", "--scenario", str(scenario), "-o", str(scenario), "--force"])
    assert rc == 2 and "is one of the inputs" in capsys.readouterr().err
    assert scenario.read_text() == before


def test_fit_params_option_and_unknown_parameter(scenario, capsys):
    rc = main(["fit", "--sim", "--scenario", str(scenario), "--params", "kfs,wheel_colour"])
    err = capsys.readouterr().err
    assert rc == 2 and "wheel_colour" in err


def test_fit_with_a_spent_budget_answers_best_so_far_marked_not_converged(scenario, tmp_path,
                                                                          capsys):
    out = tmp_path / "fit.json"
    rc = main(["fit", "--sim", "--scenario", str(scenario), "--max-evaluations", "30",
               "--json", str(out)])
    text = capsys.readouterr().out
    assert rc == 0 and "status: not converged" in text and "of 30 model evaluations" in text
    assert "fit % (simulated): accel_x" in text and " -> " in text  # before and after
    d = json.loads(out.read_text())
    assert d["converged"] is False and d["n_evaluations"] <= d["max_evaluations"] == 30


def test_bad_scenario_message_names_key_and_file(tmp_path, capsys):
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump({**SCENARIO, "sped": 1.0}))
    rc = main(["fit", "--sim", "--scenario", str(p)])
    err = capsys.readouterr().err
    assert rc == 2 and str(p) in err and "sped" in err


def test_missing_bag_and_no_input(scenario, tmp_path, capsys):
    assert main(["fit", str(tmp_path / "nope_bag"), "--scenario", str(scenario)]) == 2
    assert "nope_bag" in capsys.readouterr().err
    assert main(["fit", "--scenario", str(scenario)]) == 2
    assert "--sim" in capsys.readouterr().err


def test_compare_writes_report_and_refuses_to_overwrite(scenario, tmp_path, capsys):
    out = tmp_path / "report"
    cal = tmp_path / "true.yaml"
    cal.write_text(yaml.safe_dump({"vehicle": {"kfs": 100000, "krs": 200000, "bf": 5000,
                                               "br": 5000}}))
    rc = main(["compare", "--sim", "--scenario", str(scenario), *TRUE, "--vehicle", str(cal),
               "--out", str(out)])
    assert rc == 0
    d = json.loads((out / "compare.json").read_text())
    assert d["channels"]["gyro_y"]["fit_percent"] > 80
    assert (out / "compare_overlay.png").is_file() and (out / "compare.md").is_file()
    before = (out / "compare.json").read_text()
    rc = main(["compare", "--sim", "--scenario", str(scenario), "--out", str(out)])
    assert rc == 2 and "exists" in capsys.readouterr().err
    assert (out / "compare.json").read_text() == before
