"""The Experiment as the one way through the loop: what it simulates, what it reads, and that the
CLI and the lab reach the engines through it with the scenario's settings, altering nothing."""

import json
from pathlib import Path

import numpy as np
import pytest

from halfcar.calibration.alignment import predict_channels, simulate_aligned, simulate_drive
from halfcar.calibration.measured_drive import drive_from_imu
from halfcar.effects import get_effect
from halfcar.io.bag_read import read_imu
from halfcar.io.scenario import load_scenario
from halfcar.loop.experiment import Experiment
from halfcar.roads.profiles import ParabolicBump
from halfcar.sim.imu import PHONE_NOISE
from halfcar.vehicle.model import REST_FRACTION, settle_time
from halfcar.vehicle.params import VehicleParams

REPO = Path(__file__).resolve().parents[1]
BAG = REPO / "bags" / "suv_bump_tilted_phone"
SCEN = REPO / "bags" / "suv_bump_tilted_phone.scenario.yaml"
ROAD = ParabolicBump()


def _long_drive(effects=()):
    imu = simulate_drive(VehicleParams(), ROAD, 1.27, list(effects), noise=PHONE_NOISE,
                         rate=10.0, t_bump=2.0, duration=30.0, seed=4)
    return drive_from_imu(imu, 1.27)


def test_simulate_stops_once_the_body_is_at_rest():
    """A 30 s record with the bump at 2 s: the model is simulated ~8 s, then held at rest; the
    prediction equals the whole-record simulation to REST_FRACTION of the response."""
    v = VehicleParams()
    exp = Experiment(_long_drive(), v, ROAD, nuisance=({"t_bump": 2.0},))
    span = (ROAD.width + float(v.lf + v.lr)) / 1.27
    assert exp.duration() == pytest.approx(exp.t_ref() + span + settle_time(v, REST_FRACTION))
    assert exp.duration() < 0.4 * (exp.time_base()[-1] + 0.1)
    short = exp.predict()
    full = simulate_aligned(v, ROAD, [1.27], float(exp.time_base()[-1]) + 0.1, [],
                            rate=exp.sim_rate)[0]
    ref = predict_channels(full, exp.drives[0].t, exp.nuisance[0], list(short))
    for c in short:
        swing = np.ptp(ref[c])
        assert np.max(np.abs(short[c] - ref[c])) < 3 * REST_FRACTION * swing, c
    # an effect that acts before the bump (braking pitches the body) needs the whole record
    lead = exp.with_values(effects=(get_effect("braking_pitch"),))
    assert lead.duration() == pytest.approx(float(lead.time_base()[-1]) + 0.1)


def test_from_scenario_reads_the_bag_and_the_yaml_itself():
    sc = load_scenario(SCEN)
    exp = Experiment.from_scenario(BAG, SCEN)
    by_hand = drive_from_imu(read_imu(BAG, topic=sc.imu.topic), sc.speed)
    d = exp.drives[0]
    np.testing.assert_array_equal(d.t, by_hand.t)
    assert set(d.channels) == set(by_hand.channels)
    for c in d.channels:
        np.testing.assert_array_equal(d.channels[c], by_hand.channels[c])
    assert exp.mount == sc.imu.mount and exp.vehicle == sc.vehicle and d.speed == sc.speed
    assert exp.sensor is None and "sensor_cutoff" in exp.terms


def test_halfcar_fit_is_experiment_fit(tmp_path, capsys):
    """The CLI and the object give the same calibration (the sensor's cutoff fitted in both
    when the scenario does not give imu.sensor)."""
    from halfcar.cli import main

    out = tmp_path / "fit.json"
    assert main(["fit", str(BAG), "--scenario", str(SCEN), "--params", "kfs,bf",
                 "--json", str(out)]) == 0
    assert "sensor_cutoff" in capsys.readouterr().out
    cli = json.loads(out.read_text())
    res = Experiment.from_scenario(BAG, SCEN, parameters=("kfs", "bf")).fit()
    assert any(n.startswith("sensor_cutoff") for n in res.names)
    got = {p["name"]: p["value"] for p in cli["parameters"]}
    assert list(got) == [s.label for s in res.specs]
    for n, v in zip(got, res.values, strict=True):
        assert got[n] == pytest.approx(v, rel=1e-9, abs=1e-12), n


def test_lab_through_the_experiment_is_the_diagnosis_of_the_scenario(tmp_path):
    """The lab's first diagnosis on a bundled bag is the diagnosis engine run with exactly the
    scenario's vehicle, road, mount, sensor chain and parameters; the experiment is unaltered."""
    from halfcar.analysis.diagnose import diagnose
    from halfcar.loop.lab import run_lab

    sc = load_scenario(SCEN)
    exp = Experiment.from_scenario(BAG, sc, effects=[])
    lab = run_lab(exp, candidates=["sensor_offset"], max_steps=0)
    assert exp.nuisance == () and exp.noise == () and exp.effects == ()
    ref = diagnose(list(exp.drives), sc.vehicle, sc.road, candidates=["sensor_offset"],
                   mount=sc.imu.mount, sensor=sc.imu.sensor, parameters=["kfs", "krs", "bf", "br"])
    got = lab.steps[0].diagnosis
    assert got.verdict == ref.verdict
    assert got.base.chi2 == pytest.approx(ref.base.chi2, rel=1e-9)
    np.testing.assert_allclose(got.base.values, ref.base.values, rtol=1e-9)
    assert got.ranked[0].delta_bic == pytest.approx(ref.ranked[0].delta_bic, rel=1e-9)
    # the step's experiment is the calibrated base: its prediction is the fit's
    st = lab.steps[0].experiment
    assert st.vehicle == got.base.vehicle and st.nuisance == tuple(got.base.nuisance)
    pred, fit = st.predict(), got.base.predictions()[0]
    for c in pred:
        np.testing.assert_allclose(pred[c], fit[c], atol=1e-9)
