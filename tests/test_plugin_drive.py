"""The user's own effect with extra states, found on independent drives (issue 18, item 7).

The drive's car carries a mass on a mount (tests/indep/mount.py: written from the physics,
with gravity, in absolute coordinates, by scipy's DOP853; it never calls ``halfcar``). The
user's plug-in of the same idea (``docs/examples/engine_mount.py``, docs/effects.md) is
named in the scenario's ``effect_files``; ``halfcar lab`` diagnoses the drive (its step 0
is ``halfcar diagnose``), adds what the diagnosis names and refits. At 100 Hz and at 10 Hz
the plug-in must be named, the model with it reach the noise (reduced chi-square <= 1.2)
and its fitted parameters lie within ~2 standard errors of the truth.

Each case runs one lab loop through the command line (~20-60 s on a loaded machine), with
the plug-in and two library effects a mount's residual could be mistaken for as candidates.
The suite runs :data:`SUITE_RATES` (10 Hz: the phone's rate, through its 20 Hz low-pass); the
100 Hz case goes through the same :func:`check_plugin_case` in ``bench/bench_hidden_suite.py``
(``make bench``).
"""

import json
import os
import subprocess
from dataclasses import replace
from pathlib import Path

import pytest
import yaml
from indep.adapter import halfcar_command
from indep.car import Car
from indep.effects import Bump, Effects
from indep.mount import Mount, integrate_with_mount
from indep.sensor import CHAINS, measure
from indep.writer import write_bag, write_scenario

REPO = Path(__file__).resolve().parents[1]
PLUGIN = REPO / "docs" / "examples" / "engine_mount.py"
TRUTH = Mount(mass=120.0, freq=3.0, zeta=0.15, x=1.2)
SPEED = 10.0 / 3.6
CANDIDATES = "engine_mount,tire_damping,damper_asymmetry"
#: the scenario's vehicle: Table 3 off by a few percent, as a datasheet is
ERROR = {"kfs": 0.05, "krs": -0.04, "bf": 0.06, "br": -0.05}


def build(folder: Path, chain, seed: int) -> dict:
    car = Car()
    # 3 s of approach: the sensor noise the chi-square is whitened by is measured there (at
    # 10 Hz, 1.5 s gave 15 samples a channel and a noise 20 % low: reduced chi-square 1.26
    # for a model at the truth within 1 SE)
    motion = integrate_with_mount(car, TRUTH, Bump(), speed=SPEED, t_bump=3.0, duration=8.5,
                                  rtol=1e-8, atol=1e-10)
    samples = measure(motion, Effects(), chain, seed=seed)
    ch = samples.truth["chain"]
    bag = write_bag(folder / "drive_bag", samples, noise=(ch.accel_noise, ch.gyro_noise))
    vehicle = {k: getattr(car, k) * (1 + e) for k, e in ERROR.items()}
    scen = write_scenario(folder / "scenario.yaml", vehicle=vehicle, speed=SPEED, bump=Bump(),
                          rate=ch.rate, name="independent drive, a mass on a mount")
    data = yaml.safe_load(scen.read_text())
    data["effect_files"] = [str(PLUGIN)]  # the user's plug-in: a candidate, not in the model
    scen.write_text(yaml.safe_dump(data, sort_keys=False))
    return {"bag": bag, "scenario": scen}


#: The sensor chains of the cases, by name.
PLUGIN_CHAINS = {
    "100Hz": replace(CHAINS["phone100_lpf40"], jitter=0.0),
    "10Hz": CHAINS["phone10_lpf20"],
}
#: The cases the suite runs (each a whole lab loop); the others run in ``make bench``.
SUITE_RATES = ("10Hz",)


@pytest.mark.parametrize("rate", SUITE_RATES)
def test_lab_names_the_plug_in_and_reaches_the_noise(rate, tmp_path):
    check_plugin_case(rate, tmp_path)


def check_plugin_case(rate: str, tmp_path: Path) -> None:
    """``halfcar lab`` on the mount drive of ``rate`` names the plug-in and fits its truth."""
    info = build(tmp_path, PLUGIN_CHAINS[rate], seed=7)
    out = tmp_path / "lab"
    cmd = [*halfcar_command(), "lab", str(info["bag"]), "--scenario", str(info["scenario"]),
           "--out", str(out), "--candidates", CANDIDATES, "--max-steps", "1"]
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", MPLBACKEND="Agg",
               HALFCAR_ALLOW_EFFECT_FILES="1")  # our own plug-in: trusted (issue 22)
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=900, env=env)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    lab = json.loads((out / "lab.json").read_text())
    step0, final = lab["steps"][0], lab["steps"][-1]
    ranked = [(c["name"], c["delta_bic"]) for c in step0["diagnosis_after"]["ranked"]]
    # the diagnosis names the plug-in, and the lab adds it
    assert step0["diagnosis_after"]["verdict"] == "engine_mount", ranked
    assert lab["added"] == ["engine_mount"], (lab["stop_reason"], ranked)
    assert step0["reduced_chi2"] > 1.5  # the base model alone does not reach the noise
    assert final["reduced_chi2"] <= 1.2, (step0["reduced_chi2"], final["reduced_chi2"])
    pars = final["parameters"]
    for name in ("mass", "freq", "zeta"):
        p_ = pars[f"engine_mount.{name}"]
        truth = getattr(TRUTH, name)
        assert abs(p_["value"] - truth) <= 2.5 * p_["std_error"], (name, p_, truth)
        assert p_["std_error"] < 0.5 * truth, (name, p_)  # determined, not merely wide
    vehicle = yaml.safe_load((out / "vehicle.yaml").read_text())
    assert [e["name"] for e in vehicle["effects"]] == ["engine_mount"]
