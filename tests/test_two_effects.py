"""Two hidden effects at once, from the independent generator (tests/indep): forward selection
names the first, then the second from the model with the first -- and only when it earns its
parameters by the same rules (issue 18 item 4). Through the command line's entry
point (``halfcar.cli.main``, in this process: tests/test_independent_diagnose.py runs the command
as a process of its own); two candidates keep it to one diagnosis of ~30-70 s on a busy
machine."""

from indep.adapter import diagnose
from indep.cases import Case, build
from indep.effects import Effects


def test_forward_selection_names_both_hidden_effects(tmp_path):
    # dry friction on both axles and the phone 0.8 m ahead of and 0.3 m above the CoG
    fx = Effects(friction_front=200.0, friction_rear=200.0, sensor_x=0.8, sensor_z=0.3)
    case = Case("two_effects", "sensor_offset", fx, "F=200N+x=0.8,z=0.3", 3.0, "phone10_lpf20",
                3, also=("coulomb_friction",))
    info = build(case, tmp_path)
    out = diagnose(info["bag"], info["scenario"], tmp_path / "diag.json",
                   candidates=["coulomb_friction", "sensor_offset"], in_process=True)
    assert out["error"] is None, out["error"]
    j = out["json"]
    assert set(j["named"]) == set(case.expected_all), j["summary"]
    # one effect alone leaves the residual far above the noise; both reach it
    first = next(c for c in j["ranked"] if c["name"] == j["named"][0])
    assert first["reduced_chi2"] > 2.0
    assert j["adequate"] and j["remaining_reduced_chi2"] < 1.3
    assert any(line.startswith("second missing effect") for line in j["summary"])
