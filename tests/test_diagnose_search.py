"""The diagnosis' search: which screened candidates are refitted, refits that cannot lose the
base, forward selection against the first effect's best fit (issue 18; calibration bench
misses #22, #26, #85).

The refit rule is tested on fakes (which candidates reach a refit: no simulation); the
rest on drives from the simulator (tests/hidden_cases) or the independent generator.
"""

import math
from types import SimpleNamespace

import pytest
from hidden_cases import hidden_cases, make_drive

from halfcar import VehicleParams
from halfcar.analysis import diagnose as dg
from halfcar.effects import get_effect
from halfcar.roads.profiles import ParabolicBump

SETUP = dg._Setup([], (), None, 200.0, None, None, 900, lambda m: None)


def _refitted(monkeypatch, screened, outcomes, **kw):
    """Names of the candidates ``_refit_candidates`` refits; each refit's (dBIC, rejected)
    comes from ``outcomes``."""
    done = []

    def refit_one(b, setup, eff, *a, **k):
        done.append(eff.name)
        return SimpleNamespace(name=eff.name)

    def candidate(b, eff, res):
        dbic, rejected = outcomes[eff.name]
        c = dg.Candidate(eff.name, {}, 1.0, 1, 0.0, dbic, {}, 0.0, result=res)
        c.rejected = list(rejected)
        return c

    monkeypatch.setattr(dg, "_refit_one", refit_one)
    monkeypatch.setattr(dg, "_candidate", candidate)
    b = SimpleNamespace(drives=[SimpleNamespace(t=[0.0, 0.1])],
                        fit=SimpleNamespace(nuisance=[{}]))
    rows = [(dbic, get_effect(name), None, None, None) for name, dbic in screened]
    ranked = dg._refit_candidates(b, SETUP, rows, prune=True, **kw)
    assert {c.name for c in ranked} == {n for n, _ in screened}
    return done


def test_a_refit_the_evidence_refuses_prunes_no_other_candidate(monkeypatch):
    # #22: a refit that only escaped the base's optimum (its own parameter at off: refused)
    # reached dBIC -60 and pruned the true spring screened at -9, which was never refitted
    done = _refitted(monkeypatch, [("braking_pitch", 40.0), ("tire_damping", -12.0),
                                   ("progressive_spring", -9.0)],
                     {"braking_pitch": (-60.0, ["its parameters are at off"]),
                      "tire_damping": (-11.0, []), "progressive_spring": (-22.0, [])},
                     refit=3, threshold=10.0)
    assert "progressive_spring" in done
    # a refit that passes the gates still prunes what screens insignificantly behind it ...
    done = _refitted(monkeypatch, [("tire_damping", -300.0), ("progressive_spring", -9.0)],
                     {"tire_damping": (-250.0, []), "progressive_spring": (-22.0, [])},
                     refit=3, threshold=10.0)
    assert done == ["tire_damping"]
    # ... but not what screens significantly (#72: enveloping screened at -30 behind tyre
    # damping's -476 and pruned by its refit at -387; refitted, the enveloping wins at -600)
    done = _refitted(monkeypatch, [("tire_damping", -476.0), ("tire_enveloping", -30.0)],
                     {"tire_damping": (-387.0, []), "tire_enveloping": (-600.0, [])},
                     refit=3, threshold=10.0)
    assert done == ["tire_damping", "tire_enveloping"]


def test_a_library_effect_that_screens_well_is_refitted_beyond_the_budget(monkeypatch):
    # #26: the true offset screened at -21 behind a candidate at -36; with a budget of one
    # refit (the forward step's) it was screened only
    outcomes = {"tire_damping": (-36.0, ["z_off"]), "sensor_offset": (-99.0, []),
                "coulomb_friction": (-5.0, []), "damper_asymmetry": (-5.0, [])}
    done = _refitted(monkeypatch, [("tire_damping", -36.0), ("sensor_offset", -21.0),
                                   ("coulomb_friction", -4.0), ("damper_asymmetry", 10.0)],
                     outcomes, refit=1, threshold=10.0)
    assert done == ["tire_damping", "sensor_offset"]  # not those screened above -10
    # bounded: at most max_refits in all, however many screen well
    many = {n: (-50.0, ["z_off"]) for n in ("tire_damping", "sensor_offset",
                                            "coulomb_friction", "damper_asymmetry",
                                            "progressive_spring", "sensor_tilt")}
    done = _refitted(monkeypatch, [(n, -50.0 - i) for i, n in enumerate(many)], many,
                     refit=1, threshold=10.0, max_refits=3)
    assert len(done) == 3


def test_near_off_is_next_to_the_off_value_inside_the_bounds():
    for name in ("coulomb_friction", "progressive_spring", "tire_enveloping", "sensor_tilt"):
        eff = get_effect(name)
        near = dg.near_off(eff, 1e-3)
        for k, sp in eff.parameters.items():
            if not sp.fit:
                continue
            v = float(near.values[k])
            assert sp.lower <= v <= sp.upper
            span = abs(float(sp.default) - float(sp.off)) or abs(float(sp.upper) - sp.off)
            assert abs(v - float(sp.off)) == pytest.approx(1e-3 * span)


def test_the_second_effect_must_earn_its_parameters_against_the_first_effects_best_fit(
        monkeypatch):
    """#85: the first effect's own refit stopped far from its optimum; the second effect's
    joint refit then "earned" what the first alone can reach. Here the first effect's refit
    (and only that one) gets a budget too small to converge (reduced chi-square ~2.7); the
    joint fit with a damper asymmetry reaches the noise, and so does dry friction alone
    restarted from it: the asymmetry earns nothing, and the verdict rests on the better fit.
    (The code before this answered `unexplained`: the starved refit lost to the base.)"""
    case = next(c for c in hidden_cases() if c.name == "coulomb_friction")
    drive = make_drive(case, seed=2)
    real = dg.fit_with_effect
    calls = {"n": 0}

    def starved(drives, base, road, effect, **kw):
        if not base.effects and effect.name == "coulomb_friction":
            calls["n"] += 1
            kw["max_evaluations"] = 12  # its main refits (not the forward step's)
        return real(drives, base, road, effect, **kw)

    monkeypatch.setattr(dg, "fit_with_effect", starved)
    start = VehicleParams().replace(bf=1.4 * VehicleParams().bf)
    d = dg.diagnose(drive, start, ParabolicBump(),
                    candidates=["coulomb_friction", "damper_asymmetry"], evidence=False,
                    probe=False)
    assert calls["n"] >= 1
    assert d.named == ["coulomb_friction"], "\n".join(d.summary)
    assert d.second is not None and d.second.effect is None
    assert d.second.restarted_from == "damper_asymmetry"  # the first alone, from the joint fit
    assert d.remaining_reduced_chi2 < 1.3 and d.adequate


def test_probabilities_carry_the_calibrated_temperature():
    from halfcar.calibration.criterion import WEIGHT_TEMPERATURE, weights

    w = weights({"none": 0.0, "a": -20.0}, WEIGHT_TEMPERATURE)
    assert w["a"] == pytest.approx(1.0 / (1.0 + math.exp(-20.0 / (2 * WEIGHT_TEMPERATURE))))
    assert weights({"none": 0.0, "a": -20.0})["a"] > w["a"]  # T = 1: the plain BIC weights
    with pytest.raises(ValueError, match="temperature"):
        weights({"none": 0.0}, 0.0)


def test_a_true_effect_screened_behind_a_refused_refit_is_refitted_and_named(tmp_path):
    """Calibration bench drive #26 (independent generator, 10 Hz, 27 km/h): the phone 0.81 m
    ahead of the CoG. Tyre damping screened first (-32) and its refit, its own parameter at
    off, pruned the true offset screened at -26: `none`. Refitted, the offset wins."""
    from indep.adapter import diagnose
    from indep.cases import Case, build
    from indep.effects import Effects

    case = Case("sensor_offset", "sensor_offset", Effects(sensor_x=0.807, sensor_z=0.0312),
                "sensor_x=0.807,sensor_z=0.0312", 7.5717, "phone100_lpf40", 26,
                truth=(("kfs", 1.1913), ("krs", 1.1362), ("bf", 1.1053), ("br", 0.9991)),
                chain_changes=(("rate", 10.0), ("cutoff", 49.3), ("accel_noise", 0.0523),
                               ("gyro_noise", 0.00523), ("jitter", 0.004), ("drop", 0.01)),
                settle=3.0, min_duration=0.0)
    info = build(case, tmp_path)
    out = diagnose(info["bag"], info["scenario"], tmp_path / "diag.json",
                   candidates=["tire_damping", "sensor_offset", "braking_pitch"], timeout=600)
    assert out["error"] is None, out["error"]
    j = out["json"]
    assert j["named"] == ["sensor_offset"], j["summary"]
    offset = next(c for c in j["ranked"] if c["name"] == "sensor_offset")
    assert not offset["screened_only"] and offset["z_off"] > 2.0


def test_a_nuisance_on_its_bound_is_said():
    # an accelerometer reading 8 % high on z: beyond the gain's +-5 %, the fit puts the gain
    # on its bound, and the diagnosis says so
    from dataclasses import replace

    import numpy as np

    from halfcar import simulate
    from halfcar.calibration.fit import calibrate
    from halfcar.calibration.measured_drive import drive_from_imu
    from halfcar.sim.imu import PHONE_NOISE, synthesize_imu
    from halfcar.sim.solver import DEFAULT_SPEED

    road = ParabolicBump()
    r = simulate(VehicleParams(), road, DEFAULT_SPEED, duration=8.0,
                 x0=road.start - 1.5 * DEFAULT_SPEED)
    imu, _ = synthesize_imu(r, 100.0, noise=PHONE_NOISE, seed=5)
    drive = drive_from_imu(replace(imu, accel=imu.accel * np.array([1.0, 1.0, 1.08])),
                           DEFAULT_SPEED, name="scaled")
    fit = calibrate(drive, VehicleParams(), road, ["kfs", "krs", "bf", "br"],
                    nuisance=("t_bump", "accel_bias", "gyro_bias", "speed_scale", "accel_gain"))
    said = dg.nuisance_at_bound(fit)
    assert any(s.startswith("accel_gain_z[0] = 0.05") for s in said), said
    assert not any(s.startswith("accel_gain_x") for s in said), said


def test_a_braking_refit_stuck_above_the_base_is_refitted_from_the_base(monkeypatch):
    """#25: braking's refit (always run: its screening says nothing) stopped above the base
    fit (dBIC +110) and braking was not named; from the base's converged point with the
    effect next to off it reached -312. Here its first refit gets a budget too small to
    converge from a poor start (the grid's worst magnitude). The guarantee is "no worse
    than the base", not "the truth found": from next to off this drive's braking reaches
    only dBIC -4 (its decel x h_cg has no gradient at decel 0)."""
    case = next(c for c in hidden_cases() if c.name == "braking_pitch")
    drive = make_drive(case, seed=1)
    real_fit, real_start = dg.fit_with_effect, dg.best_start
    calls = {"n": 0}

    def worst_start(drives, base, road, starts, **kw):  # the start, far from the truth
        _, t_bump = real_start(drives, base, road, starts, **kw)
        return starts[-1], t_bump

    def starved(drives, base, road, effect, **kw):
        if effect.name == "braking_pitch" and not base.effects:
            calls["n"] += 1
            if calls["n"] == 1:
                kw["max_evaluations"] = 12
                calls["stuck"] = real_fit(drives, base, road, effect, **kw)
                return calls["stuck"]
        return real_fit(drives, base, road, effect, **kw)

    monkeypatch.setattr(dg, "best_start", worst_start)
    monkeypatch.setattr(dg, "fit_with_effect", starved)
    d = dg.diagnose(drive, VehicleParams(), ParabolicBump(), candidates=["braking_pitch"],
                    evidence=False, probe=False, second=False)
    assert calls["n"] >= 2  # the stuck refit and the one from the base's point
    assert calls["stuck"].chi2 > d.base.chi2  # stuck above the base ...
    braking = next(c for c in d.ranked if c.name == "braking_pitch")
    # ... replaced by the refit from the base's point, which ends near the base (its
    # integrator's offset at off aside) and far below the stuck refit
    assert braking.chi2 < calls["stuck"].chi2 - 10.0
    assert braking.chi2 < d.base.chi2 + 0.5 * (calls["stuck"].chi2 - d.base.chi2)
