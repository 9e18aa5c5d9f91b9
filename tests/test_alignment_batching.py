"""The aligned simulation's batching, and a braking drive stated at the speed at the bump.

(a) Grouping a batch by speed (the solver's stacked path: one road time base per speed) gives
    the per-vehicle answer to rounding, with and without state-dependent effect forces.
(b) ``braking_pitch`` takes the drive's speed as the speed at the bump (what a scenario's GPS
    speed is) and reproduces the independent generator's braking drive (tests/indep), which
    is written apart from ``halfcar.effects`` with its own integrator.
"""

import numpy as np
import pytest
from indep import Car, Effects, integrate

from halfcar import ParabolicBump, VehicleParams
from halfcar.calibration.alignment import (
    needs_full_lead,
    road_reference,
    simulate_aligned,
    simulate_effect_groups,
    start_position,
)
from halfcar.effects import Context, get_effect
from halfcar.sim.effects_sim import simulate_effects
from halfcar.sim.solver import simulate_road, time_grid

ROAD = ParabolicBump()


def _jacobian_like_batch():
    """A finite-difference Jacobian's batch: a dozen vehicles at one speed, one at another."""
    base = VehicleParams()
    vehicles = [base] + [base.replace(**{k: getattr(base, k) * (1 + 1e-5)})
                         for k in ("kfs", "krs", "bf", "br")]
    vehicles += [base.replace(kfs=1.2e5), base.replace(br=4000.0)]
    speeds = np.array([3.0] * len(vehicles) + [3.0 * (1 + 1e-5)])
    vehicles.append(base)
    return vehicles, speeds


def test_grouping_by_speed_equals_the_per_vehicle_tracks():
    vehicles, speeds = _jacobian_like_batch()
    batch = VehicleParams.stack(vehicles)
    duration, t_ref = 4.0, 0.5
    got = simulate_aligned(batch, ROAD, speeds, duration, t_ref=t_ref, rate=500.0)
    # the solver's per-vehicle path: one (B, N) track, a track per member
    t = time_grid(duration, 500.0)
    xf = road_reference(ROAD) + speeds[:, None] * (t[None, :] - t_ref)
    states, u = simulate_road(batch, ROAD, t, xf)
    for i, r in enumerate(got):
        peak = np.abs(states[i]).max(axis=0)
        assert np.all(np.abs(r.states[0] - states[i]) <= 1e-12 * peak + 1e-300)
        assert np.array_equal(r.front_position, xf[i])
        assert np.allclose(r.u[0], u[i], rtol=0, atol=1e-15)
        assert r.speed == speeds[i]
    # the members of the odd speed differ from their twin at the common speed
    assert np.abs(got[-1].states[0] - got[0].states[0]).max() > 0


@pytest.mark.parametrize("effect", [
    get_effect("coulomb_friction", force_front=200.0, force_rear=150.0),  # per-step loop
    get_effect("tire_damping", c_front=2000.0, c_rear=2000.0),  # linear: split by speed
])
def test_groups_of_other_speeds_in_one_call_equal_one_call_each(effect):
    vehicles, speeds = _jacobian_like_batch()
    groups = [(v, [effect], float(s)) for v, s in zip(vehicles, speeds, strict=True)]
    got = simulate_effect_groups(groups, ROAD, 4.0, rate=200.0)
    for g, r in zip(groups, got, strict=True):
        one = simulate_effect_groups([g], ROAD, 4.0, rate=200.0)[0]
        peak = np.abs(one.states[0]).max(axis=0)
        assert np.all(np.abs(r.states[0] - one.states[0]) <= 1e-12 * peak)
        assert r.speed == g[2]


def test_a_road_driven_external_force_does_not_need_the_approach():
    assert not needs_full_lead([get_effect("tire_damping")])
    assert needs_full_lead([get_effect("braking_pitch")])
    assert not needs_full_lead([get_effect("coulomb_friction"), get_effect("sensor_tilt")])


def test_braking_speed_is_the_speed_at_the_bump():
    v_bump, a, t_ref = 6.0, 2.0, 3.0
    e = get_effect("braking_pitch", decel=a, h_cg=0.7)
    veh = VehicleParams()
    ref = road_reference(ROAD)
    x0 = start_position(veh, [e], v_bump, t_ref, ref)
    # braked all the way: it started at v + a t_ref and covered (v + a t / 2) t
    assert x0 == pytest.approx(ref - (v_bump + 0.5 * a * t_ref) * t_ref, rel=1e-12)
    r = simulate_effects(veh, ROAD, v_bump, [e], duration=6.0, rate=1000.0, x0=x0)
    xf = r.tyre_position[0, :, 0]
    k = int(np.searchsorted(r.t, t_ref))
    assert xf[k] == pytest.approx(ref, abs=1e-9)
    assert np.gradient(xf, r.t)[k] == pytest.approx(v_bump, abs=1e-6)
    # the start speed from the position agrees with the closed form
    p = {k: v[:, None] for k, v in veh.arrays(1).items()}
    ctx = Context(p=p, v=e.bind(1), batch=1, speed=v_bump, ref=ref, x0=x0)
    assert float(e.start_speed(ctx, x0, v_bump)[0, 0]) == pytest.approx(v_bump + a * t_ref)
    # braking that starts after the bump leaves the speed at the bump as the start speed
    late = get_effect("braking_pitch", decel=a, onset=t_ref)
    x0 = ref - v_bump * (t_ref - 0.5)  # at v_bump it meets the bump before braking starts
    ctx = Context(p=p, v=late.bind(1), batch=1, speed=v_bump, ref=ref, x0=x0)
    assert float(late.start_speed(ctx, x0, v_bump)[0, 0]) == v_bump
    # braking from `onset` before the bump: v0^2 + 2 a onset v0 = v^2 + 2 a d
    mid = get_effect("braking_pitch", decel=a, onset=1.0)
    x0 = start_position(veh, [mid], v_bump, t_ref, ref)
    ctx = Context(p=p, v=mid.bind(1), batch=1, speed=v_bump, ref=ref, x0=x0)
    assert float(mid.start_speed(ctx, x0, v_bump)[0, 0]) == pytest.approx(
        v_bump + a * (t_ref - 1.0), rel=1e-12)


def test_braking_reproduces_the_independent_generators_braking_drive():
    # The generator: braked from before the record until it stops, `speed` when the front
    # tyre meets the bump at t_bump, starting in the braked equilibrium.
    speed, a, h, t_bump, duration = 3.0, 1.0, 0.7, 1.0, 5.0
    m = integrate(Car(), Effects(decel=a, cg_height=h), speed=speed, t_bump=t_bump,
                  duration=duration, rate=1000.0, rtol=1e-9, atol=1e-11)
    veh = VehicleParams()
    e = get_effect("braking_pitch", decel=a, h_cg=h)
    x0 = start_position(veh, [e], speed, t_bump, road_reference(ROAD))
    r = simulate_effects(veh, ROAD, speed, [e], duration=duration, rate=1000.0, x0=x0)
    # the same path: the front tyre's position (started faster, stopped 3 s after the bump)
    assert np.allclose(r.tyre_position[0, :, 0], m.front_position, rtol=0, atol=1e-9)
    # the same motion: pitch about the unbraked rest, body accelerations
    pitch = m.q[3] - m.pitch_rest
    assert np.abs(r.pitch[0] - pitch).max() < 2e-3 * np.abs(pitch).max()
    for mine, theirs in ((r.heave_acceleration[0], m.qdd[2]),
                         (r.pitch_acceleration[0], m.qdd[3])):
        assert np.abs(mine - theirs).max() < 1e-2 * np.abs(theirs).max()
    assert np.allclose(r.longitudinal_acceleration[0], m.ax, atol=1e-12)


def test_a_cached_observation_is_never_held_short_for_a_later_caller():
    """predict_channels' fine-grid cache: a first caller whose drive ends early (a late bump
    arrival) must not leave a cut observation that a second caller reaching further reads."""
    from halfcar.calibration.alignment import predict_channels, simulate_aligned
    from halfcar.sim.sensor_chain import SensorChain

    resp = simulate_aligned(VehicleParams(), ParabolicBump(), [2.0], 8.0, [], rate=500.0)[0]
    t = np.arange(0.0, 6.0, 0.01)
    sensor = SensorChain(cutoff_hz=20.0)
    cache: dict = {}
    predict_channels(resp, t, {"t_bump": 4.0}, ["accel_z"], sensor=sensor, cache=cache)
    early = predict_channels(resp, t, {"t_bump": 0.5}, ["accel_z"], sensor=sensor, cache=cache)
    fresh = predict_channels(resp, t, {"t_bump": 0.5}, ["accel_z"], sensor=sensor)
    np.testing.assert_array_equal(early["accel_z"], fresh["accel_z"])
