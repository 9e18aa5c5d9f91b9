"""``halfcar doe`` writes a report and a JSON whose numbers agree with the simulator."""

import json

import pytest

from halfcar.cli import main
from halfcar.roads.profiles import ParabolicBump
from halfcar.sim.solver import simulate
from halfcar.vehicle.params import VehicleParams


def test_doe_cli_report_and_json(tmp_path, capsys):
    out = tmp_path / "rep"
    rc = main(["doe", "--factors", "kfs,bf", "--levels", "3", "--no-direct", "--speeds-kmh",
               "10", "--goal", "peak_acceleration:min", "--goal", "wk_rms:min::::2:1",
               "--pareto", "3", "--out", str(out)])
    assert rc == 0
    md = (out / "report.md").read_text()
    assert "Table 4 layout" in md and "ANOVA" in md and "non-dominated" in md
    assert (out / "main_effects_0.png").stat().st_size > 1000
    data = json.loads((out / "report.json").read_text())
    rec = data["recommended"]
    s = simulate(VehicleParams().replace(**rec), ParabolicBump(), 10 / 3.6, rate=500).summary()
    conf = data["confirmation"]["bump@10.00km/h"]["Optimised (simulated)"]
    assert conf["peak_acceleration (m/s^2)"] == pytest.approx(s["peak_acceleration"][0])
    assert data["desirability"]["bump@10.00km/h"][1]["weight"] == 2.0
    assert "pareto" in data and data["pareto"]["n_runs"] == 9


def test_doe_cli_bad_goal_is_a_clean_error(tmp_path, capsys):
    rc = main(["doe", "--goal", "peak_accel:min", "--out", str(tmp_path)])
    assert rc == 2
    assert "unknown response 'peak_accel'" in capsys.readouterr().err
