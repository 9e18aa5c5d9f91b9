"""An effect next to its off value reproduces the exact linear solver (the base model).

A candidate effect starts next to off (the diagnosis' ``near_off``); if the integrator
there differs from the base model's exact solution, the candidate starts behind the base
and is missed. Braking (a speed profile), tyre enveloping (an enveloping patch) and a
unilateral tyre (wheel lift-off) leave the exact polynomial-road path: their road was held
linear between samples, which on the paper's bump at the diagnosis' 200 Hz was 7 phone
sigmas (chi-square 1035 over a 400 Hz drive) off, before the hold was refined where the
road curves (bench/bench_effect_off.py).
"""

import numpy as np
import pytest

from halfcar import ParabolicBump, VehicleParams, simulate
from halfcar.analysis.diagnose import near_off
from halfcar.effects import get_effect
from halfcar.sim.effects_sim import observe, simulate_effects

SIGMA = {"accel_z": 0.02, "accel_x": 0.02, "gyro_y": 0.002}  # a phone's noise


def _channels(obs):
    return {"accel_z": obs["accel"][:, 2], "accel_x": obs["accel"][:, 0],
            "gyro_y": obs["gyro"][:, 1]}


@pytest.mark.parametrize("rate", [200.0, 500.0])
@pytest.mark.parametrize("names", [("braking_pitch",), ("tire_enveloping",),
                                   ("wheel_liftoff",),
                                   # a state-dependent force too: the integrator's path
                                   ("braking_pitch", "coulomb_friction"),
                                   ("tire_enveloping", "progressive_spring")])
@pytest.mark.parametrize("speed", [10.0, 7.18])
def test_effect_next_to_off_is_the_linear_solver(names, rate, speed):
    params, road = VehicleParams(), ParabolicBump()
    ref = simulate(params, road, speed, rate=rate)
    r = simulate_effects(params, road, speed, [near_off(get_effect(n), 1e-6) for n in names],
                         duration=float(ref.t[-1]), rate=rate)
    t = np.arange(0.0, ref.t[-1], 1.0 / 400.0)  # a 400 Hz phone
    a, b = _channels(observe(ref, t)), _channels(observe(r, t))
    d = np.concatenate([(b[k] - a[k]) / s for k, s in SIGMA.items()])
    # the signal itself is hundreds of sigmas: the test can see a hold error
    assert np.max(np.abs(a["accel_z"])) / SIGMA["accel_z"] > 50
    assert d @ d < 1.0, f"chi-square gap {d @ d:.2f} over the drive"
    assert np.max(np.abs(d)) < 0.1, f"largest difference {np.max(np.abs(d)):.3f} sigma"



def test_a_lifting_wheel_keeps_its_member_apart_in_a_batch():
    """Lift-off next to off and in earnest in one batch over a big fast bump: the member
    whose wheel lifts is run again on the plain hold (so its lifted wheel sees the road as
    its cancelling force does), the other keeps the refined hold; each equals its own run."""
    road, speed = ParabolicBump(height_m=0.1), 15.0
    vals = np.array([1e-6, 5.0])
    both = simulate_effects(None, road, speed, [get_effect("wheel_liftoff",
                                                           unload_factor=vals)])
    assert np.any(both.tyre_force_extra[1] != 0) and not np.any(both.tyre_force_extra[0])
    for i, v in enumerate(vals):
        one = simulate_effects(None, road, speed,
                               [get_effect("wheel_liftoff", unload_factor=float(v))],
                               duration=float(both.t[-1]))
        assert np.allclose(both.states[i], one.states[0], rtol=0,
                           atol=1e-12 * np.max(np.abs(one.states)))
    ref = simulate(None, road, speed, duration=float(both.t[-1]))
    assert (np.max(np.abs(both.states[0] - ref.states[0]))
            < 1e-4 * np.max(np.abs(ref.states[0])))


# -- the fit's set-up: an effect next to off is the base model's fit problem ------------------

FIT_NUISANCE = ("t_bump", "gyro_bias", "speed_scale", "accel_bias", "accel_gain")


def _phone_drive_400hz(t_bump):
    """A 400 Hz drive from the solver's own simulate + synthesize_imu, the bump arriving
    ``t_bump`` s after the first sample (off the fit's simulation grid)."""
    from halfcar.calibration.measured_drive import drive_from_imu
    from halfcar.sim.imu import IMU_NOISE, synthesize_imu

    params, road, speed = VehicleParams(), ParabolicBump(), 7.18
    r = simulate(params, road, speed, duration=5.0, x0=road.start - t_bump * speed, rate=2000.0)
    imu, _ = synthesize_imu(r, 400.0, noise=IMU_NOISE, seed=3)
    return drive_from_imu(imu, speed, name="phone400"), params, road


@pytest.mark.parametrize("name", ["braking_pitch", "progressive_spring", "coulomb_friction",
                                  "tire_damping", "damper_asymmetry", "sensor_tilt"])
def test_a_fit_started_next_to_off_starts_at_the_base_models_chi_square(name):
    """The diagnosis refits a candidate from the base's converged point with the effect next
    to off (``near_off``: a descent from there cannot end above the base). On bench #7 (400 Hz)
    braking started +211 chi-square behind the base, a spring +11.5: the start of a parameter
    bounded below by its off value was moved to 1e-3 of its span (braking's 0.008 m/s^2), and
    braking's simulation, which starts with the recording, put the bump on another phase of
    the 200 Hz grid than the base's (+72 alone)."""
    from halfcar.calibration.fit import calibrate
    from halfcar.calibration.problem import FitProblem

    t_bump = 1.1297  # 0.94 of a 200 Hz step off the grid, and a lead longer than T_REF
    drive, params, road = _phone_drive_400hz(t_bump)
    kw = dict(nuisance=FIT_NUISANCE, sim_rate=200.0)
    fit = calibrate(drive, params.replace(kfs=params.kfs * 1.1), road, nuisance=FIT_NUISANCE,
                    sim_rate=200.0, reweight=False)
    eff = near_off(get_effect(name), 1e-6)
    t0 = [n["t_bump"] for n in fit.nuisance]
    base = FitProblem([drive], fit.vehicle, road, ["kfs", "krs", "bf", "br"], t_bump0=t0,
                      nuisance0=fit.nuisance, **kw)
    names = ["kfs", "krs", "bf", "br"] + [f"{name}.{k}" for k, p in eff.parameters.items()
                                          if p.fit]
    with_eff = FitProblem([drive], fit.vehicle, road, names, effects=[eff], t_bump0=t0,
                          nuisance0=fit.nuisance, **kw)
    for p in (base, with_eff):
        p.set_sigma(fit.noise)
    rb, re = base.residuals(base.z0), with_eff.residuals(with_eff.z0)
    assert rb @ rb < 1.5 * rb.size  # the base's converged point
    # (what is left, ~3 for braking, is the integrator's 0.02-sigma difference at the bump
    # peak, where the base itself misses the data most: its cross term with that residual)
    assert re @ re - rb @ rb < 5.0, f"{name} starts {re @ re - rb @ rb:+.1f} behind the base"


def test_the_full_lead_keeps_the_base_models_grid_phase():
    from halfcar.calibration.alignment import T_REF, full_lead_t_ref

    for lead in (0.2, 0.5, 1.1297, 1.13, 2.0001, 3.7):
        for rate in (200.0, 500.0):
            t = full_lead_t_ref(lead, rate)
            assert lead <= t < lead + 1.0 / rate + 1e-12
            steps = (t - T_REF) * rate
            assert abs(steps - round(steps)) < 1e-9
