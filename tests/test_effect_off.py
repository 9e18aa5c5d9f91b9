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
