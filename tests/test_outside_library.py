"""Drives whose physics is outside the library, diagnosed end to end (issue 18, items 3, 5).

Made by the independent generator (tests/indep: its own car, integrator and phone chain): a
digressive damper (blow-off valve above 0.08 m/s, slope 30 %) at 10 Hz, and the noise-only
control. Short drives, one library candidate (dry friction, the library's closest shape to a
digressive damper: it took the last session's drives as "coulomb_friction (partly)") and,
for the damper, only the damper-curve probe keep each diagnosis to seconds of CPU;
bench/bench_outside_library.py runs the full library and both probes on the bump stop, the
mounted mass and the regenerated variants.
"""

import json

from indep.cases import Case, build
from indep.effects import Effects

from halfcar.io.scenario import load_scenario
from halfcar.loop.experiment import Experiment

ZERO = {k: 0.0 for k in ("kfs", "krs", "bf", "br")}


def _diagnose(case, tmp_path, **kw):
    info = build(case, tmp_path)
    exp = Experiment.from_scenario(info["bag"], load_scenario(info["scenario"]))
    return exp.diagnose(candidates=["coulomb_friction"], **kw)


def test_a_digressive_damper_is_not_called_a_library_effect_and_its_residual_is_said(
        tmp_path):
    case = Case("digressive_damper", None, Effects(damper_knee=0.08, damper_knee_ratio=0.3),
                "knee=0.08,r=0.3", 6.0, "phone10_lpf20", 5)
    d = _diagnose(case, tmp_path, probe=("damper_curve",))  # one family: a short test
    # honest: not a library effect, or at least not adequate
    assert d.verdict_kind == "outside_library" or d.adequate is False, d.summary
    assert d.verdict_kind != "effect"
    # the probe's damper curve reads the valve: the slope above the knee well under linear
    assert d.probe is not None and d.probe["effect"] == "damper_curve", d.summary
    pars = d.probe["parameters"]
    assert pars["r_compression"]["value"] < 0.7 and pars["r_rebound"]["value"] < 0.7
    assert 0.02 < pars["v_knee"]["value"] < 0.3
    assert "digressive" in d.probe["describes"]
    desc = d.residual_description
    assert desc["channel"]["channel"] in ("accel_z", "gyro_y", "accel_x")
    assert desc["location"]["front_on_s"] < desc["location"]["rear_on_s"]
    out = json.loads(json.dumps(d.to_dict()))  # plain JSON, numbers and units
    assert out["verdict_kind"] == d.verdict_kind
    assert out["remaining_reduced_chi2"] > 1.5 and out["adequate"] is False
    assert set(out["residual_description"]) >= {"channel", "location", "band", "amplitude"}


def test_the_noise_only_control_stays_none_and_runs_no_probe(tmp_path):
    case = Case("noise_only", None, Effects(), "-", 4.57 / 3.6, "phone10_lpf20", 8,
                vehicle_error=ZERO, chain_changes=(("cutoff", 30.0),))
    d = _diagnose(case, tmp_path)
    assert (d.verdict, d.verdict_kind) == ("none", "none")
    assert d.probe is None and d.residual_description is None
