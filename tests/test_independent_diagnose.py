"""``halfcar diagnose`` on three drives of the independent set (tests/indep), as a user runs it.

A small subset of the hit-rate set (docs/hidden_effects.md, bench/bench_independent.py): one
control (through the part of the sensor chain the diagnosis models today) and two effects at
10 Hz (through a real phone's chain, low-pass included). Each is written as a rosbag2 and a
scenario YAML silent about the effect and the sensor chain, and diagnosed through the command
line (``indep.adapter``). To keep the suite fast each run tries two or three candidates
(``--candidates``): the hidden one and the usual false alarms of the full set. Each run takes
~10-40 s on a busy machine; deselect with ``-k "not independent_diagnose"``.

The suite runs :data:`SUITE_KEYS` (the control and the damper); ``sensor_offset`` goes through
the same :func:`check_indep_case` in ``bench/bench_hidden_suite.py`` (``make bench``). The
suite still names the same offset (0.8 m ahead, 0.3 m above, 10 Hz through the 20 Hz
low-pass) on an independent drive through the command line, beside a friction, in
tests/test_two_effects.py.
"""

from dataclasses import replace

import pytest
from indep.adapter import diagnose
from indep.cases import MAGNITUDES, Case, build
from indep.sensor import CHAINS

SLOW = 4.57 / 3.6
#: What today's diagnosis models: white noise and a gyro bias at exact stamps. (It fits no
#: accelerometer bias, so a phone's 0.03 m/s^2 on x is named ``sensor_tilt``; with the
#: phone's low-pass, stamp jitter or a 1 % scale error the bench's controls raise false
#: alarms too: docs/hidden_effects.md.)
MODELLED = replace(CHAINS["phone10_nolpf"], jitter=0.0, drop=0.0, accel_scale=0.0, accel_bias=0.0)
CASES = {
    # A 5 % vehicle error and the modelled nuisances only: calibration alone explains it.
    "control": (Case("noise_only", None, speed=SLOW, chain="phone10_nolpf", seed=21,
                     vehicle_error={"kfs": 0.05, "krs": -0.05, "bf": 0.05, "br": -0.05}),
                ["tire_enveloping", "sensor_tilt"]),
    # Rebound three times compression, through a phone with its ~20 Hz low-pass.
    "damper_asymmetry": (Case("damper_asymmetry", "damper_asymmetry",
                              MAGNITUDES["damper_asymmetry"][0][1], "R=3", 3.0,
                              "phone10_lpf20", 21), ["damper_asymmetry", "tire_enveloping"]),
    # The phone 0.8 m ahead of and 0.3 m above the CoG, where the scenario puts it at the CoG.
    "sensor_offset": (Case("sensor_offset", "sensor_offset", MAGNITUDES["sensor_offset"][0][1],
                           "x=0.8,z=0.3", SLOW, "phone10_lpf20", 21),
                      ["sensor_offset", "tire_enveloping"]),
}


#: The cases the suite runs (each a whole ``halfcar diagnose``); the rest run in ``make bench``.
SUITE_KEYS = ("control", "damper_asymmetry")
#: The cases run as a ``halfcar`` process of their own (the command as a user starts it); the
#: others call its entry point with the same arguments in this process (``in_process``).
SUBPROCESS_KEYS = ("control",)


@pytest.mark.parametrize("key", SUITE_KEYS)
def test_independent_diagnose_names_the_hidden_effect(key, tmp_path):
    check_indep_case(key, tmp_path)


def check_indep_case(key, tmp_path):
    """``halfcar diagnose`` on the drive of ``CASES[key]`` gives its verdict (and dBIC < -10)."""
    case, candidates = CASES[key]
    info = build(case, tmp_path, chain=MODELLED if case.effect is None else None)
    out = diagnose(info["bag"], info["scenario"], tmp_path / "diag.json", candidates=candidates,
                   timeout=600, in_process=key not in SUBPROCESS_KEYS)
    assert out["error"] is None, out["error"]
    ranked = [(c["name"], c["delta_bic"]) for c in out["json"]["ranked"]]
    assert out["verdict"] == case.expected, ranked
    if case.effect is not None:
        assert out["verdict_dbic"] < -10, ranked  # named on the diagnosis' own threshold
