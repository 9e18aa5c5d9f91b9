"""The lab loop, ``halfcar diagnose`` / ``halfcar lab`` user errors, and the demo report.

Diagnosis runs are slow (tens of seconds each on a loaded machine), so this
file runs three in total: the demo (a hidden-effect drive: two diagnoses, the
second with the effect active) and one control drive (noise only).
"""

import json
import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import yaml

from halfcar.calibration.alignment import simulate_drive
from halfcar.calibration.measured_drive import drive_from_imu
from halfcar.cli import main
from halfcar.effects import get_effect
from halfcar.io.scenario import load_vehicle_yaml
from halfcar.loop.experiment import Experiment
from halfcar.loop.lab import interactive_chooser, run_lab
from halfcar.reports.story import HIDDEN_EFFECT, make_hidden_effect_bag
from halfcar.roads.profiles import ParabolicBump
from halfcar.sim.imu import PHONE_NOISE
from halfcar.vehicle.params import VehicleParams

REPO = Path(__file__).resolve().parents[1]
#: The bundled drive the demo tells its story on, and what it hides (from its JSON).
BUNDLED = REPO / "bags" / "suv_bump_10kmh_effect"
HIDDEN = json.loads((REPO / "bags" / "suv_bump_10kmh_effect.json").read_text())[
    "hidden_effects"][0]

SPEED = 4.57 / 3.6
#: Few candidates keep the diagnoses short; the decoys are effects a friction residual
#: could be mistaken for (both change how the suspension dissipates energy).
CANDIDATES = "coulomb_friction,tire_damping,damper_asymmetry"
SCENARIO = {"speed": SPEED, "road": {"type": "bump", "height": 0.04, "width": 0.40},
            "imu": {"rate": 10}}


# -- the demo / the lab loop on a drive with a hidden effect -------------------------------

def test_demo_tells_the_whole_story(tmp_path, capsys):
    # one test (not a fixture shared by several): under pytest-xdist a module fixture
    # would run once per worker, and this is the slow part of the file
    out = tmp_path / "demo"
    rc = main(["demo", "--out", str(out), "--candidates", CANDIDATES, "--max-steps", "2",
               "--refit", "1"])
    assert rc == 0
    check_phone_bag(out, capsys.readouterr().out)
    check_report_sections(out)
    check_lab_names_the_hidden_effect_and_the_error_falls(out)
    check_error_falls_table(out)
    check_vehicle_yaml_and_recommendation(out)


def check_phone_bag(demo_out, printed):
    """The demo's phone bag is a whole rosbag2 folder, named by its final path."""
    import math

    from halfcar.io import bag_read

    bag = demo_out / "suv_bump_phone"  # a rosbag2 folder, not a ROS 1 .bag file
    assert "suv_bump_phone" in printed and (bag / "metadata.yaml").is_file()
    assert ".partial-" not in printed  # messages name the final paths, not the staged copy
    assert sorted(p.name for p in demo_out.parent.iterdir() if p.name.startswith(
        f".{demo_out.name}")) == []  # no partial or lock left beside the output
    imu, truth = bag_read.read_imu(bag), bag_read.read_truth(bag)
    assert len(imu) == len(truth) and imu.rate == pytest.approx(10.0, rel=0.02)
    assert math.degrees(np.max(np.abs(truth.pitch))) > 0.5


def check_report_sections(demo_out):
    md = (demo_out / "report.md").read_text()
    for title in ("The paper's SUV", "The drive", "Estimate", "Compare: the model as given",
                  "Diagnose: which effect is missing?", "Add it and refit: the error falls",
                  "DOE on the corrected model", "Recommended coefficients"):
        assert f". {title}" in md, title
    assert "It hides an effect" in md and BUNDLED.name in md  # says which drive and why
    for img in re.findall(r"!\[[^]]*\]\(([^)]+)\)", md):
        assert (demo_out / img).is_file(), img
    assert (demo_out / "report.html").is_file()


def check_lab_names_the_hidden_effect_and_the_error_falls(demo_out):
    lab = json.loads((demo_out / "lab" / "lab.json").read_text())
    steps = lab["steps"]
    assert lab["added"] == [HIDDEN["name"]]
    assert lab["stop_reason"] == "nothing significant left"
    assert steps[-1]["diagnosis_after"]["verdict"] == "none"
    fits = [s["fit_percent_mean"] for s in steps]
    chi2 = [s["chi2"] for s in steps]
    assert all(b > a for a, b in zip(fits, fits[1:], strict=False))
    assert all(b < a for a, b in zip(chi2, chi2[1:], strict=False))
    # the BIC penalty is paid: the effect is worth its parameters
    assert steps[1]["bic"] < steps[0]["bic"] - 10
    # the recovered effect parameters are those hidden (phone noise, a 4.7 s drive)
    for k, v in HIDDEN.items():
        if k != "name":
            got = steps[1]["parameters"][f"{HIDDEN['name']}.{k}"]["value"]
            assert got == pytest.approx(v, rel=0.3), k


def check_error_falls_table(demo_out):
    md = (demo_out / "report.md").read_text()
    sec = md.split(". Add it and refit: the error falls")[1].split("\n## ")[0]
    rows = [r for r in sec.splitlines() if r.startswith("| ") and r[2].isdigit()]
    assert len(rows) == 2
    head = next(r for r in sec.splitlines() if r.startswith("| step"))
    cols = [c.strip() for c in head.strip("|").split("|")]
    cells = [[c.strip() for c in r.strip("|").split("|")] for r in rows]
    i_fit, i_chi = cols.index("mean fit %"), cols.index("chi-square")
    assert float(cells[1][i_fit]) > float(cells[0][i_fit])
    assert float(cells[1][i_chi]) < float(cells[0][i_chi])
    assert cells[1][1] == HIDDEN["name"]


def check_vehicle_yaml_and_recommendation(demo_out):
    v = load_vehicle_yaml(demo_out / "lab" / "vehicle.yaml")
    doc = yaml.safe_load((demo_out / "lab" / "vehicle.yaml").read_text())
    assert [e["name"] for e in doc["effects"]] == [HIDDEN["name"]]
    md = (demo_out / "report.md").read_text()
    sec = md.split(". Recommended coefficients")[1]
    for name in ("kfs", "krs", "bf", "br"):
        row = next(r for r in sec.splitlines() if r.startswith(f"| {name} |"))
        old, new = (float(c) for c in row.strip("|").split("|")[1:3])
        assert old == pytest.approx(float(getattr(v, name)), rel=1e-5)
        # inside the +-20 % box (the report prints 6 significant digits)
        assert 0.8 * old * (1 - 1e-4) <= new <= 1.2 * old * (1 + 1e-4)


def test_generated_drive_hides_the_effect_and_carries_truth(tmp_path):
    from halfcar.calibration.alignment import T_REF, predict_channels, simulate_aligned
    from halfcar.io.bag_read import read_imu, read_truth

    info = make_hidden_effect_bag(tmp_path / "bag", speed=SPEED, duration=6.0, t_bump=1.5)
    imu, truth = read_imu(tmp_path / "bag"), read_truth(tmp_path / "bag")
    np.testing.assert_allclose(truth.t, imu.t, atol=1e-6)
    assert info["effect"]["name"] == HIDDEN_EFFECT[0]
    # the IMU is the effect model's observation plus noise: the residual against the model
    # *with* the effect is noise (phone accel std 0.03), against the model without it is not
    eff = get_effect(HIDDEN_EFFECT[0], **HIDDEN_EFFECT[1])
    from halfcar.reports.story import true_vehicle

    res = {}
    for name, effs in (("with", [eff]), ("without", [])):
        r = simulate_aligned(true_vehicle(), ParabolicBump(), [SPEED], 6.0, effs)[0]
        pred = predict_channels(r, imu.t, {"t_bump": 1.5}, ["accel_z"], effs)
        res[name] = float(np.std(imu.accel[:, 2] - pred["accel_z"]))
    assert res["with"] < 0.05 < res["without"]
    # the truth's pitch is the effect model's pitch (paper sign)
    r = simulate_aligned(true_vehicle(), ParabolicBump(), [SPEED], 6.0, [eff], rate=1000.0)[0]
    np.testing.assert_allclose(truth.pitch, np.interp(imu.t - 1.5 + T_REF, r.t, r.pitch[0]),
                               atol=2e-4)


# -- control: nothing to find ---------------------------------------------------------------

def test_lab_on_a_noise_only_drive_stops_at_step_0():
    v = VehicleParams()
    truth = v.replace(kfs=float(v.kfs) * 1.1)  # a parameter mismatch is not an effect
    imu = simulate_drive(truth, ParabolicBump(), SPEED, noise=PHONE_NOISE, t_bump=1.5,
                         duration=7.0, seed=3)
    res = run_lab(Experiment(drive_from_imu(imu, SPEED), v, ParabolicBump()),
                  candidates=CANDIDATES.split(","), max_steps=2)
    assert res.added == []
    assert len(res.steps) == 1
    assert res.stop_reason == "nothing significant left"
    assert res.steps[0].diagnosis.verdict == "none"
    # calibration absorbed the mismatch: the model is at the noise level
    assert res.steps[0].reduced_chi2 < 1.5
    assert float(res.final.result.vehicle.kfs) == pytest.approx(float(truth.kfs), rel=0.15)


# -- interactive choice ---------------------------------------------------------------------

def _fake_diag(verdict):
    ranked = [SimpleNamespace(name=verdict if verdict != "none" else "tire_damping",
                              delta_bic=-50.0)]
    return SimpleNamespace(verdict=verdict, effect=None if verdict == "none" else verdict,
                           summary=["..."], ranked=ranked)


@pytest.mark.parametrize("answers, verdict, expected", [
    ([""], "coulomb_friction", "coulomb_friction"),  # accept the suggestion
    (["s"], "coulomb_friction", None),  # stop
    (["no_such_effect", "tire_damping"], "coulomb_friction", "tire_damping"),  # re-asks
    (["coulomb_friction", "stop"], "none", None),  # an already-added effect is refused
    ([""], "none", None),  # nothing significant: Enter stops
])
def test_interactive_chooser(answers, verdict, expected):
    it = iter(answers)
    said = []
    choose = interactive_chooser(read=lambda prompt: next(it), write=said.append)
    assert choose(_fake_diag(verdict), 0, ["coulomb_friction"] if verdict == "none" else []) \
        == expected
    assert any("diagnosis" in s for s in said)


def test_interactive_chooser_end_of_input_stops():
    def eof(prompt):
        raise EOFError

    assert interactive_chooser(read=eof, write=lambda s: None)(
        _fake_diag("coulomb_friction"), 0, []) is None


# -- CLI user errors (fail before any fitting) ---------------------------------------------

@pytest.fixture
def scenario(tmp_path):
    p = tmp_path / "drive.yaml"
    p.write_text(yaml.safe_dump(SCENARIO))
    return p


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    from halfcar.io.bag_write import write_imu_bag

    imu = simulate_drive(VehicleParams(), ParabolicBump(), SPEED,
                         [get_effect("coulomb_friction")], noise=PHONE_NOISE, duration=4.0)
    return write_imu_bag(tmp_path_factory.mktemp("bag") / "drive", imu, topic="/phone/imu")


@pytest.mark.parametrize("cmd", ["lab", "diagnose"])
def test_missing_bag(cmd, scenario, tmp_path, capsys):
    extra = ["--out", str(tmp_path / "o")]
    assert main([cmd, str(tmp_path / "nope"), "--scenario", str(scenario), *extra]) == 2
    assert "bag not found" in capsys.readouterr().err


@pytest.mark.parametrize("cmd", ["lab", "diagnose"])
def test_missing_topic_names_the_topics_present(cmd, scenario, bag, tmp_path, capsys):
    rc = main([cmd, str(bag), "--scenario", str(scenario), "--topic", "/imu",
               "--out", str(tmp_path / "o")])
    assert rc == 2
    err = capsys.readouterr().err
    assert "/imu" in err and "/phone/imu" in err


def test_lab_does_not_overwrite_existing_outputs(scenario, bag, tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "vehicle.yaml").write_text("mine")
    assert main(["lab", str(bag), "--scenario", str(scenario), "--out", str(out)]) == 2
    assert "exists; not overwriting" in capsys.readouterr().err
    assert (out / "vehicle.yaml").read_text() == "mine"


def test_diagnose_does_not_overwrite_json_or_its_inputs(scenario, bag, tmp_path, capsys):
    js = tmp_path / "d.json"
    js.write_text("{}")
    assert main(["diagnose", str(bag), "--scenario", str(scenario), "--json", str(js)]) == 2
    assert "exists; not overwriting" in capsys.readouterr().err
    assert js.read_text() == "{}"
    before = scenario.read_text()
    assert main(["diagnose", str(bag), "--scenario", str(scenario), "--json", str(scenario),
                 "--force"]) == 2
    assert "one of the inputs" in capsys.readouterr().err
    assert scenario.read_text() == before


def test_lab_unknown_effect_names_fail_early(scenario, bag, tmp_path, capsys):
    rc = main(["lab", str(bag), "--scenario", str(scenario), "--out", str(tmp_path / "o"),
               "--add", "flux_capacitor"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "flux_capacitor" in err and "coulomb_friction" in err
    rc = main(["diagnose", str(bag), "--scenario", str(scenario), "--candidates", "warp_drive"])
    assert rc == 2
    assert "warp_drive" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_lab_effect_file_errors(scenario, bag, tmp_path, capsys):
    bad = tmp_path / "mine.py"
    bad.write_text("x = 1\n")
    rc = main(["lab", str(bag), "--scenario", str(scenario), "--out", str(tmp_path / "o"),
               "--effect-file", str(bad)])
    assert rc == 2
    assert "defines no Effect subclass" in capsys.readouterr().err


def test_diagnose_cli_writes_json_and_report(tmp_path, capsys):
    # a short diagnosis: measurement-only candidates need no nonlinear simulation
    sc = dict(SCENARIO, effects=[{"name": "sensor_offset", "values": {"x": 0.9, "z": 0.0}}])
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(sc))
    js, out = tmp_path / "d.json", tmp_path / "rep"
    rc = main(["diagnose", "--sim", "--sim-duration", "6", "--sim-t-bump", "1.5",
               "--scenario", str(p), "--candidates", "sensor_offset,sensor_tilt",
               "--json", str(js), "--out", str(out)])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "verdict: sensor_offset" in printed
    d = json.loads(js.read_text())
    assert d["verdict"] == "sensor_offset"
    top = d["ranked"][0]
    assert top["name"] == "sensor_offset"
    assert top["parameters"]["x"]["value"] == pytest.approx(0.9, abs=0.2)
    assert top["criterion"]["delta_bic"] < -10
    before = np.mean(list(top["fit_percent_before"].values()))
    after = np.mean(list(top["fit_percent_after"].values()))
    assert after > before == pytest.approx(d["base_fit_percent_mean"])
    md = (out / "diagnose.md").read_text()
    assert "Verdict: sensor_offset" in md and "| 1 | sensor_offset |" in md
    assert (out / "diagnose_sensor_offset.png").is_file()
    assert json.loads((out / "diagnose.json").read_text())["verdict"] == "sensor_offset"


def test_lab_user_choice_then_diagnosis(tmp_path):
    # cheap diagnoses: measurement-only effects need no nonlinear simulation
    v = VehicleParams()
    imu = simulate_drive(v, ParabolicBump(), SPEED, [get_effect("sensor_offset", x=0.9)],
                         noise=PHONE_NOISE, t_bump=1.5, duration=6.0, seed=5)
    exp = Experiment(drive_from_imu(imu, SPEED), v, ParabolicBump())
    res = run_lab(exp, add=["sensor_tilt"], candidates=["sensor_offset", "sensor_tilt"],
                  max_steps=3)
    assert exp.effects == () and exp.nuisance == ()  # the input is not altered
    # each step's calibrated experiment predicts what its fit predicts
    for st in res.steps:
        assert [e.name for e in st.experiment.effects] == [e.name for e in st.effects]
        pred, ref = st.experiment.predict(), st.result.predictions()[0]
        for c in pred:
            np.testing.assert_allclose(pred[c], ref[c], atol=1e-6)
    # the user's (wrong) choice is tried first and not kept (it makes the model worse); then
    # the loop follows the diagnosis of the kept model; then nothing is left
    assert [r.added for r in res.rejected] == ["sensor_tilt"], res.rejected
    assert res.rejected[0].chosen_by == "user" and res.rejected[0].delta_bic > 0 or (
        "chi2/dof" in res.rejected[0].reason)
    assert res.added == ["sensor_offset"]
    assert [s.chosen_by for s in res.steps] == ["start", "diagnosis"]
    assert res.stop_reason == "nothing significant left"
    assert res.steps[1].chi2 < res.steps[0].chi2
    x = res.final.parameters()["sensor_offset.x"]["value"]
    assert x == pytest.approx(0.9, abs=0.2)
    # the final vehicle YAML lists the kept effect with its fitted values, the report the
    # history and the refused step
    from halfcar.reports.lab_report import write_lab_report

    paths = write_lab_report(res, tmp_path)
    doc = yaml.safe_load(paths["vehicle"].read_text())
    assert [e["name"] for e in doc["effects"]] == ["sensor_offset"]
    assert doc["effects"][0]["values"]["x"] == pytest.approx(x)
    assert "not added (made the model worse): sensor_tilt" in paths["markdown"].read_text()
    assert json.loads(paths["json"].read_text())["rejected"][0]["added"] == "sensor_tilt"
    md = paths["markdown"].read_text()
    assert "| 1 | sensor_offset | diagnosis |" in md and "| sensor_tilt | user |" not in md
    assert json.loads(paths["json"].read_text())["added"] == ["sensor_offset"]
    with pytest.raises(FileExistsError):  # the vehicle YAML is not replaced without force
        write_lab_report(res, tmp_path)
