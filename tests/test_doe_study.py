"""Responses, the full procedure and the paper example against independent simulations."""

import math

import numpy as np
import pytest

from halfcar.doe import iso2631
from halfcar.doe.design import FactorSpace
from halfcar.doe.paper import PAPER_PEAK_ACCELERATION, find_paper_speed, peak_acceleration_vs_speed
from halfcar.doe.responses import RESPONSES, Manoeuvre, evaluate
from halfcar.doe.study import DoeConfig, compare_across, run_study
from halfcar.doe.vehicle import load_vehicle, vehicle_from_mapping
from halfcar.roads.profiles import ParabolicBump
from halfcar.sim.solver import simulate
from halfcar.vehicle.params import ParameterError, VehicleParams


def test_responses_match_the_response_object():
    vp = VehicleParams(kfs=np.array([80e3, 120e3]), br=np.array([6000.0, 4000.0]))
    sc = Manoeuvre(ParabolicBump(), 2.0)
    tab = evaluate(vp, [sc], list(RESPONSES), rate=500, chunk=1)  # chunking must not matter
    r = simulate(vp, ParabolicBump(), 2.0, rate=500)
    s = r.summary()
    np.testing.assert_allclose(tab.get("peak_acceleration"), s["peak_acceleration"], rtol=1e-12)
    np.testing.assert_allclose(tab.get("peak_pitch"), s["peak_pitch"], rtol=1e-12)
    np.testing.assert_allclose(tab.get("peak_travel"),
                               np.maximum(s["peak_travel_front"], s["peak_travel_rear"]))
    np.testing.assert_allclose(tab.get("wk_rms"),
                               iso2631.weighted_rms(r.heave_acceleration, 500), rtol=1e-10)
    np.testing.assert_allclose(tab.get("vdv"), iso2631.vdv(r.heave_acceleration, 500), rtol=1e-10)
    tyre = np.stack([s["peak_tyre_force_front"], s["peak_tyre_force_rear"]], 1)
    np.testing.assert_allclose(tab.get("peak_tyre_load"), tyre.max(1))
    np.testing.assert_allclose(tab.get("tyre_load_ratio"),
                               (tyre / r.static_tyre_load()).max(1))


def test_study_confirmation_is_an_independent_simulation():
    cfg = DoeConfig(factors=["kfs", "br"], levels=3, direct=False, rate=500,
                    scenarios=[Manoeuvre(ParabolicBump(), 2.0)])
    res = run_study(cfg)
    rec = res.recommended
    assert set(rec) == {"kfs", "br"}
    for n, f in zip(res.space.names, res.space.factors, strict=True):
        assert f.low - 1e-6 <= rec[n] <= f.high + 1e-6
    conf = res.confirmation[0]
    s0 = simulate(VehicleParams(), ParabolicBump(), 2.0, rate=500).summary()
    s1 = simulate(VehicleParams().replace(**rec), ParabolicBump(), 2.0, rate=500).summary()
    assert conf.loc["Original", "peak_acceleration (m/s^2)"] == pytest.approx(
        s0["peak_acceleration"][0], rel=1e-12)
    assert conf.loc["Optimised (simulated)", "peak_pitch (deg)"] == pytest.approx(
        math.degrees(s1["peak_pitch"][0]), rel=1e-12)
    assert conf.loc["% change (simulated)", "peak_acceleration (m/s^2)"] == pytest.approx(
        100 * (s1["peak_acceleration"][0] / s0["peak_acceleration"][0] - 1), rel=1e-9)
    # The quadratic surface predicts the simulated optimum closely, and the optimum is
    # at least as desirable as every design point (the optimiser started from them).
    pred = conf.loc["Optimised (predicted)", "peak_acceleration (m/s^2)"]
    assert pred == pytest.approx(s1["peak_acceleration"][0], rel=0.03)
    D_design = res.desirability[0]({r: res.table[:, 0, j]
                                    for j, r in enumerate(cfg.responses)})
    assert res.surrogate.D >= D_design.max() - 1e-9
    assert "peak_acceleration" in res.summary()


def test_robust_study_over_speeds_improves_the_worst_case():
    sp = [Manoeuvre(ParabolicBump(), v / 3.6) for v in (5.0, 25.0)]
    common = dict(factors=["krs", "br"], levels=3, direct=False, rate=500)
    worst = run_study(DoeConfig(scenarios=sp, aggregate="worst", **common))
    nominal = run_study(DoeConfig(scenarios=sp[:1], **common))
    # Worst-case D over both speeds, evaluated on the surfaces, is no worse for the
    # robust optimum than for the single-speed optimum.
    def worst_D(x):
        return min(ds({r: fs[r].predict(x[None, :]) for r in ds.responses})[0]
                   for ds, fs in zip(worst.desirability, worst.fits, strict=True))
    assert worst_D(worst.surrogate.coded) >= worst_D(nominal.surrogate.coded) - 1e-9
    df = compare_across(worst.space, {"robust": worst.surrogate.coded}, sp, ["peak_pitch"], 500)
    assert len(df) == 2 and set(df.speed_kmh.round(6)) == {5.0, 25.0}


def test_paper_speed_root():
    s = find_paper_speed()
    assert 4.0 < 3.6 * s.speed < 5.0
    assert s.bracket[0] <= s.speed <= s.bracket[1]
    # Independent check with the plain simulator.
    peak = simulate(VehicleParams(), ParabolicBump(), s.speed, rate=1000).summary()
    assert peak["peak_acceleration"][0] == pytest.approx(PAPER_PEAK_ACCELERATION, abs=1e-5)
    # The batched speed scan equals separate simulate() calls.
    v = np.array([1.1, 1.4])
    ref = [simulate(VehicleParams(), ParabolicBump(), x, rate=1000).summary()
           ["peak_acceleration"][0] for x in v]
    np.testing.assert_allclose(peak_acceleration_vs_speed(v), ref, rtol=1e-9)


def test_vehicle_yaml_both_schemas(tmp_path):
    flat = tmp_path / "flat.yaml"
    flat.write_text("kfs: 91000\nbr: 4800.5\n")
    nested = tmp_path / "nested.yaml"
    nested.write_text("fit: {rmse: 0.1}\nvehicle:\n  kfs: 91000\n  m3: 1700\n")
    v, given = load_vehicle(flat)
    assert (v.kfs, v.br, v.krs) == (91000, 4800.5, 200000.0) and given == ["br", "kfs"]
    v, given = load_vehicle(nested)
    assert (v.kfs, v.m3) == (91000, 1700) and given == ["kfs", "m3"]
    with pytest.raises(ParameterError, match="kxx"):
        vehicle_from_mapping({"vehicle": {"kxx": 1.0}})
    with pytest.raises(FileNotFoundError):
        load_vehicle(tmp_path / "missing.yaml")
    sp = FactorSpace.around(v, ["kfs"], 10)
    assert sp.factors[0].high == pytest.approx(1.1 * 91000)


def test_doe_core_and_cli_never_import_rclpy():
    import subprocess
    import sys

    code = ("import sys, halfcar.doe.study, halfcar.doe.paper, halfcar.doe.pareto, "
            "halfcar.doe.report, halfcar.doe.settings, halfcar.cli.doe; "
            "assert 'rclpy' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
