"""Each effect of the registry: data simulated with it at 10 Hz phone noise, calibrated with it.

Stated tolerance (docs/fitcompare.md): every fitted parameter is recovered within
3.5 standard errors, and the effect's primary parameter (its first parameter
fitted by default) has a standard error below 25 % of its value (it is
identifiable at 10 Hz). The vehicle and the speed are
known; the bump arrival time and the sensor biases are fitted. New effects are
covered automatically (defaults: the effect's default values as truth, 0.6x
about the off value as the start); the conditions below only make an effect
act (e.g. a speed at which the wheel lifts off).
"""

import zlib

import numpy as np
import pytest

from halfcar import ParabolicBump, VehicleParams
from halfcar.calibration.alignment import effect_fit_parameters, simulate_drive
from halfcar.calibration.fit import calibrate
from halfcar.calibration.measured_drive import drive_from_imu
from halfcar.effects import available_effects, effect_class
from halfcar.sim.imu import PHONE_NOISE
from halfcar.sim.solver import DEFAULT_SPEED

VEHICLE = VehicleParams()
ROAD = ParabolicBump()
NOISE = {"accel_x": PHONE_NOISE.accel_std, "accel_z": PHONE_NOISE.accel_std,
         "gyro_y": PHONE_NOISE.gyro_std}
#: Drive conditions under which an effect acts strongly enough to be seen at 10 Hz.
CONDITIONS = {
    # braking starts 0.5 s into the recording, the car does not stop within it
    "braking_pitch": {"truth": {"decel": 0.15, "onset": 0.5}},
    # the tyre only lifts off on a fast crossing; a lighter preload lifts it sooner
    "wheel_liftoff": {"speed": 4.0, "truth": {"unload_factor": 2.0}},
    # tyre damping acts on wheel hop (15-17 Hz, aliased at 10 Hz): fast and large
    "tire_damping": {"speed": 4.0, "truth": {"c_front": 3000.0, "c_rear": 3000.0}},
}


def truth_values(cls, overrides):
    out = {}
    for k, p in cls.parameters.items():
        fit = getattr(p, "fit", True)
        out[k] = p.default if (p.default != p.off or not fit) else p.off + 0.25 * (p.upper - p.off)
    out.update(overrides)
    return out


@pytest.mark.parametrize("name", available_effects())
def test_effect_parameter_is_recovered(name):
    cls = effect_class(name)
    cond = CONDITIONS.get(name, {})
    speed = cond.get("speed", DEFAULT_SPEED)
    truth = truth_values(cls, cond.get("truth", {}))
    true_effect = cls(**truth)
    fitted = effect_fit_parameters(true_effect)
    assert fitted, f"effect {name} has no parameter to fit"
    start = {k: (p.off + 0.6 * (truth[k] - p.off)) if f"{name}.{k}" in fitted else truth[k]
             for k, p in cls.parameters.items()}
    seed = zlib.crc32(name.encode()) % 1000
    imu = simulate_drive(VEHICLE, ROAD, speed, [true_effect], noise=PHONE_NOISE, seed=seed,
                         duration=5.0, t_bump=1.0)
    drive = drive_from_imu(imu, speed, noise=NOISE)
    res = calibrate(drive, VEHICLE, ROAD, fitted, effects=[cls(**start)],
                    nuisance=("t_bump", "accel_bias", "gyro_bias"))
    for i, p in enumerate(fitted):
        k = p.split(".", 1)[1]
        est, se = res.estimates[p], res.errors[p]
        assert np.isfinite(se) and abs(est - truth[k]) <= 3.5 * se, (p, est, se, truth[k])
        if i == 0:
            assert se < 0.25 * abs(truth[k]), (p, se, truth[k])
    assert abs(res.estimates["t_bump[0]"] - 1.0) < 0.02


def test_user_effect_file_from_the_scenario_is_loaded_and_fitted(tmp_path):
    from halfcar.effects.loader import build_effects
    from halfcar.io.scenario import scenario_from_dict
    from halfcar.loop.experiment import Experiment

    (tmp_path / "my_effects.py").write_text('''
import numpy as np
from halfcar.effects import Effect, EffectParameter


class BodyDrag(Effect):
    """Aerodynamic-like heave damping of the body: F = -c x3' on the heave coordinate."""

    name = "user_body_drag"
    parameters = {"c": EffectParameter(800.0, 0.0, 20000.0, "N s/m", "heave drag")}

    def force(self, ctx, t, q, qdot, u, udot, z=None):
        f = np.zeros(np.broadcast_shapes(qdot.shape))
        f[..., 2] = -ctx.v["c"] * qdot[..., 2]
        return f
''')
    scen = scenario_from_dict({
        "speed": DEFAULT_SPEED, "road": {"type": "bump"},
        "imu": {"noise": {"accel_std": 0.03, "gyro_std": 0.003}},
        "effects": [{"name": "user_body_drag", "values": {"c": 1000.0}}],
        "effect_files": ["my_effects.py"],
        "fit": {"parameters": ["user_body_drag.c"], "nuisance": ["t_bump", "accel_bias",
                                                                 "gyro_bias"]},
    }, source="user.yaml", base_dir=tmp_path)
    true_effect = build_effects(scen)[0].replace(c=3000.0)
    imu = simulate_drive(VEHICLE, ROAD, DEFAULT_SPEED, [true_effect], noise=PHONE_NOISE,
                         seed=5, duration=6.0, t_bump=1.0)
    res = Experiment.from_scenario(drive_from_imu(imu, DEFAULT_SPEED), scen).fit()
    est, se = res.estimates["user_body_drag.c"], res.errors["user_body_drag.c"]
    assert abs(est - 3000.0) < 3.5 * se and se < 0.25 * 3000.0


def test_unknown_effect_name_lists_the_known_ones():
    from halfcar.effects.loader import build_effects
    from halfcar.io.scenario import scenario_from_dict

    scen = scenario_from_dict({"speed": 1.0, "road": {"type": "bump"},
                               "effects": ["no_such_effect"]}, source="s.yaml")
    with pytest.raises(ValueError, match="unknown effect 'no_such_effect'.*coulomb_friction"):
        build_effects(scen)


def test_bic_prefers_the_effect_only_when_the_data_have_it():
    cls = effect_class("tire_enveloping")
    fitted = ["bf", "br"]

    def bic_pair(truth_effects, seed):
        imu = simulate_drive(VEHICLE, ROAD, DEFAULT_SPEED, truth_effects, noise=PHONE_NOISE,
                             seed=seed, duration=5.0, t_bump=1.0)
        drive = drive_from_imu(imu, DEFAULT_SPEED)
        base = calibrate(drive, VEHICLE, ROAD, fitted)
        with_effect = calibrate(drive, VEHICLE, ROAD, fitted + ["tire_enveloping.patch_length"],
                                effects=[cls(patch_length=0.1)])
        return base.bic(), with_effect.bic()

    base, eff = bic_pair([cls(patch_length=0.25)], seed=41)
    assert eff < base - 10  # decisive evidence for the effect that is there
    base, eff = bic_pair([], seed=42)
    assert eff > base  # an effect that is not there does not pay for its parameter


def test_braking_refit_recovers_from_a_constant_speed_misalignment():
    # braking from the start of the recording: a constant-speed fit places the bump ~0.5 s
    # late; the speed-profile scan re-aligns it jointly with the deceleration
    cls = effect_class("braking_pitch")
    truth = cls(decel=0.5, h_cg=0.7)
    speed = 12 / 3.6
    imu = simulate_drive(VEHICLE, ROAD, speed, [truth], noise=PHONE_NOISE, seed=11,
                         duration=8.0, t_bump=1.5)
    drive = drive_from_imu(imu, speed, noise=NOISE)
    res = calibrate(drive, VEHICLE, ROAD, ["braking_pitch.decel", "braking_pitch.h_cg"],
                    effects=[cls(decel=0.2, h_cg=0.6)],
                    nuisance=("t_bump", "accel_bias", "gyro_bias"), t_bump0=[2.0])
    est, se = res.estimates["braking_pitch.decel"], res.errors["braking_pitch.decel"]
    assert abs(est - 0.5) < 3.5 * se and se < 0.05
    assert abs(res.estimates["t_bump[0]"] - 1.5) < 0.02
