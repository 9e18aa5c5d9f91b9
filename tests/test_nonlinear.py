"""simulate_effects and observe: the linear limit, solve_ivp, batches, accelerations, errors."""

import numpy as np
import pytest
from effects_reference import reference_states

from halfcar import ParabolicBump, VehicleParams, simulate, synthesize_imu
from halfcar.effects import available_effects, effect_class, get_effect
from halfcar.sim.effects_sim import observe, simulate_effects
from halfcar.sim.imu import ImuMount

BUILTIN = ["braking_pitch", "coulomb_friction", "damper_asymmetry", "progressive_spring",
           "sensor_offset", "sensor_tilt", "tire_damping", "tire_enveloping", "wheel_liftoff"]


def _rel(a, b):
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


def test_no_effect_is_exactly_the_linear_solver():
    p = VehicleParams()
    got = simulate_effects(p, None, effects=())
    want = simulate(p)
    assert np.array_equal(got.states, want.states) and np.array_equal(got.t, want.t)
    assert type(got) is type(want)


@pytest.mark.parametrize("max_step", [None, 0.0005, 0.005])
def test_every_effect_switched_off_reproduces_the_linear_solver(max_step):
    # Runs the nonlinear integrator (all nine hooks active, all forces zero): with the
    # default force step, with sub-steps below the output step, and with a 5x coarser one.
    p = VehicleParams(kfs=np.array([9e4, 1.1e5]), br=np.array([4000.0, 6000.0]))
    effects = [effect_class(n).off() for n in BUILTIN]
    got = simulate_effects(p, None, effects=effects, max_step=max_step, duration=3.0)
    want = simulate(p, duration=3.0)
    assert got.force_step is not None  # the integrator ran
    for name in ("states", "heave_acceleration", "pitch_acceleration"):
        assert _rel(getattr(got, name), getattr(want, name)) <= 1e-6, name


def test_measurement_only_effects_leave_the_dynamics_linear():
    got = simulate_effects(None, None, effects=["sensor_offset", "sensor_tilt"])
    assert np.array_equal(got.states, simulate().states)
    assert [e.name for e in got.effects] == ["sensor_offset", "sensor_tilt"]


def test_all_effects_on_agree_with_solve_ivp():
    effects = [
        get_effect("tire_damping", c_front=800.0, c_rear=800.0),
        get_effect("damper_asymmetry", asymmetry=0.4),
        get_effect("coulomb_friction", force_front=150.0, force_rear=120.0),
        get_effect("progressive_spring", k3_front=3e7, k3_rear=3e7, bumpstop_k=2e5,
                   bumpstop_gap=0.01),
        get_effect("tire_enveloping", patch_length=0.15),
        get_effect("wheel_liftoff", unload_factor=1.5),
        get_effect("braking_pitch", decel=2.0, onset=0.3),
        get_effect("sensor_offset"), get_effect("sensor_tilt"),
    ]
    road = ParabolicBump(0.05, 0.40)
    r = simulate_effects(None, road, 3.0, effects, duration=1.1)
    # Every effect is doing something at this magnitude.
    lin = simulate(None, road, 3.0, duration=1.1, x0=float(r.tyre_position[0, 0, 0]))
    assert _rel(r.states[0, :, 3], lin.states[0, :, 3]) > 0.1
    q = r.states[0]
    front_tyre = VehicleParams().kft * (r.u[0, :, 0] - q[:, 0]) + r.static_tyre_load()[0, 0] / 1.5
    assert front_tyre.min() < 0  # the front wheel leaves the road
    ref = reference_states(r, rtol=1e-8, atol=1e-10)
    err = np.max(np.abs(q - ref), axis=0) / np.max(np.abs(ref), axis=0)
    # Body states (x3, phi and rates) within 0.2 % of their peak, wheels within 1 %: the
    # 1 kHz first-order hold of the road alone costs ~0.15 % on the wheel rates.
    assert np.all(err[[2, 3, 6, 7]] < 2e-3), err
    assert np.all(err < 1e-2), err


def test_a_batch_of_effect_parameter_sets_equals_one_run_each():
    forces = np.array([0.0, 100.0, 250.0])
    patches = np.array([0.0, 0.1, 0.2])
    batch = [get_effect("coulomb_friction", force_front=forces, force_rear=50.0),
             get_effect("tire_enveloping", patch_length=patches)]
    r = simulate_effects(None, None, effects=batch)
    assert r.states.shape[0] == 3
    t = np.arange(0.0, 5.0, 0.1)
    obs = observe(r, t)
    for i in range(3):
        one = simulate_effects(None, None, effects=[
            get_effect("coulomb_friction", force_front=forces[i], force_rear=50.0),
            get_effect("tire_enveloping", patch_length=patches[i])])
        assert np.allclose(r.states[i], one.states[0], rtol=0, atol=1e-14)
        single = r.single(i)
        assert np.allclose(observe(single, t)["pitch"], obs["pitch"][i])
        assert single.effects[0].values["force_front"] == forces[i]
    assert _rel(r.states[2], r.states[0]) > 0.05
    with pytest.raises(ValueError, match="one length"):
        simulate_effects(VehicleParams(kfs=np.array([1e5, 2e5])), None, effects=batch)


def test_per_vehicle_speeds_and_start_positions_equal_one_run_each():
    speeds = np.array([1.0, 1.3, 2.0])
    x0 = 5.0 - 0.5 * speeds  # each front tyre meets the bump at 0.5 s
    for effects in ([], [get_effect("braking_pitch", decel=0.3, onset=0.2),
                         get_effect("damper_asymmetry", asymmetry=np.array([0.1, 0.2, 0.3]))]):
        r = simulate_effects(None, None, speeds, effects, duration=3.0, x0=x0)
        assert r.states.shape[0] == 3 and np.allclose(r.speed, speeds)
        for i in range(3):
            one = simulate_effects(None, None, float(speeds[i]),
                                   [e.replace(**{k: float(np.ravel(v)[min(i, np.size(v) - 1)])
                                                 for k, v in e.values.items()})
                                    for e in effects],
                                   duration=3.0, x0=float(x0[i]))
            assert np.allclose(r.states[i], one.states[0], rtol=0, atol=1e-12)
            assert r.single(i).speed == speeds[i]
        xf = r.tyre_position[:, :, 0]
        if not effects:
            assert np.allclose(xf[:, 500], 5.0, atol=1e-12)
        else:  # braking: each front tyre crosses the bump (x = 5 m) at its stated speed
            for i in range(3):
                k = int(np.searchsorted(xf[i], 5.0))
                v = (xf[i, k] - xf[i, k - 1]) / (r.t[k] - r.t[k - 1])
                assert v == pytest.approx(speeds[i], abs=1e-3)


def test_simulate_many_stacks_cases_into_one_call():
    from halfcar.sim.effects_sim import simulate_many

    base = VehicleParams()
    vehicles = [base, base.replace(kfs=1.2e5), base.replace(br=4000.0)]
    speeds = [1.27, 1.3, 1.2]
    sets = [[get_effect("coulomb_friction", force_front=f), get_effect("sensor_offset", x=x)]
            for f, x in ((50.0, 0.1), (80.0, 0.1), (50.0, 0.4))]
    x0s = [5.0 - 0.5 * v for v in speeds]
    got = simulate_many(vehicles, None, speeds, sets, x0s=x0s, duration=3.0)
    t = np.arange(0.0, 3.0, 0.1)
    for v, sp, es, x0, r in zip(vehicles, speeds, sets, x0s, got, strict=True):
        one = simulate_effects(v, None, sp, es, duration=3.0, x0=x0)
        assert np.allclose(r.states, one.states, rtol=0, atol=1e-12)
        assert np.allclose(observe(r, t)["accel"], observe(one, t)["accel"], atol=1e-12)
    with pytest.raises(ValueError, match="same effects in the same order"):
        simulate_many(vehicles[:2], None, speeds[:2], [sets[0], sets[0][::-1]])


def test_accelerations_include_the_effect_forces():
    r = simulate_effects(None, ParabolicBump(0.05, 0.4), 3.0,
                         [get_effect("coulomb_friction", force_front=300.0, force_rear=300.0),
                          get_effect("damper_asymmetry", asymmetry=0.5)], rate=2000)
    lin = simulate(None, ParabolicBump(0.05, 0.4), 3.0, rate=2000)
    fd = np.gradient(r.states[0, :, 6], r.t)  # from the simulated heave rate
    assert _rel(r.heave_acceleration[0], fd) < 4e-2
    assert _rel(lin.heave_acceleration[0], fd) > 0.2
    fd_pitch = np.gradient(r.states[0, :, 7], r.t)
    assert _rel(r.pitch_acceleration[0], fd_pitch) < 4e-2


def test_observe_agrees_with_the_imu_model_for_a_plain_response():
    mount = ImuMount(position=(0.3, 0.1, 0.2), rpy=(0.0, 0.05, 0.0))
    r = simulate()
    _, truth = synthesize_imu(r, 10.0, mount=mount)
    obs = observe(r, truth.t, mount=mount)
    assert np.allclose(obs["accel"], truth.accel)
    assert np.allclose(obs["gyro"], truth.gyro)
    assert np.allclose(obs["vertical_acceleration"], truth.vertical_acceleration)
    assert np.allclose(obs["pitch"], truth.pitch)
    assert np.allclose(obs["sensor_pitch"], truth.pitch - 0.05)
    # Measurement effects add to the given mount.
    shifted = observe(r, truth.t, effects=[get_effect("sensor_offset", x=0.2, z=0.0)],
                      mount=mount)
    _, moved = synthesize_imu(r, 10.0, mount=ImuMount(position=(0.5, 0.1, 0.2),
                                                      rpy=(0.0, 0.05, 0.0)))
    assert np.allclose(shifted["accel"], moved.accel)


def test_bad_inputs_are_named():
    with pytest.raises(ValueError, match="speed must be finite and > 0"):
        simulate_effects(None, None, -1.0, ["tire_damping"])
    with pytest.raises(ValueError, match="max_step must be > 0"):
        simulate_effects(None, None, effects=["damper_asymmetry"], max_step=-1.0)
    with pytest.raises(ValueError, match="unknown effect"):
        simulate_effects(None, None, effects=["suspension_magic"])
    r = simulate_effects(None, None, effects=[get_effect("damper_asymmetry")])
    with pytest.raises(ValueError, match="batch of 3 parameter sets"):
        observe(r, [0.0, 1.0], effects=[get_effect("sensor_tilt", pitch=np.zeros(3))])
    with pytest.raises(ValueError, match="run past the simulated"):
        observe(r, [0.0, r.t[-1] + 1.0])
    before = observe(r, [-2.0, -1.0])  # at rest before the drive
    assert np.allclose(before["accel"], [0.0, 0.0, 9.80665]) and np.all(before["pitch"] == 0)
    assert set(BUILTIN) <= set(available_effects())


def test_a_malformed_or_diverging_user_effect_is_named():
    from halfcar.effects import Effect, EffectParameter

    class WrongShape(Effect):
        """Returns two numbers instead of four generalised forces."""

        name = "wrong_shape_test"
        parameters = {"k": EffectParameter(1.0, 0.0, 2.0, "1", "anything")}

        def force(self, ctx, t, q, qdot, u, udot, z=None):
            return np.zeros(q.shape[:-1] + (2,))

    with pytest.raises(ValueError, match=r"'wrong_shape_test': force must return .*\(1, 1, 4\)"):
        simulate_effects(None, None, effects=[WrongShape()])

    class Unstable(Effect):
        """A huge negative body stiffness: the explicit force step cannot follow it."""

        name = "unstable_test"
        parameters = {"k": EffectParameter(1e9, 0.0, 1e10, "N/m", "negative stiffness")}

        def force(self, ctx, t, q, qdot, u, udot, z=None):
            f = np.zeros(q.shape)
            f[..., 2] = ctx.v["k"] * q[..., 2]
            return f

    with pytest.raises(FloatingPointError, match="unstable_test.*smaller max_step"):
        simulate_effects(None, None, effects=[Unstable()], duration=3.0)


def test_the_suspension_only_loop_equals_the_generic_one():
    from halfcar.effects import Effect

    class Nothing(Effect):
        """A state-dependent force that is always zero: it sends the run down the generic loop."""

        name = "nothing_test"
        parameters = {}

        def force(self, ctx, t, q, qdot, u, udot, z=None):
            return np.zeros(q.shape)

    effects = [get_effect("coulomb_friction", force_front=np.array([150.0, 300.0]),
                          force_rear=120.0),
               get_effect("progressive_spring", k3_front=3e7, k3_rear=3e7, bumpstop_k=2e5,
                          bumpstop_gap=0.01),
               get_effect("damper_asymmetry", asymmetry=0.4)]
    fused = simulate_effects(None, ParabolicBump(), 3.0, effects, duration=2.0, rate=200.0)
    generic = simulate_effects(None, ParabolicBump(), 3.0, [*effects, Nothing()], duration=2.0,
                               rate=200.0)
    peak = np.abs(generic.states).max(axis=(0, 1))
    assert np.all(np.abs(fused.states - generic.states).max(axis=(0, 1)) <= 1e-12 * peak)
    assert np.allclose(fused.force, generic.force, rtol=0, atol=1e-9 * np.abs(generic.force).max())
    lin = simulate(None, ParabolicBump(), 3.0, duration=2.0, rate=200.0)
    assert _rel(fused.states[0], lin.states[0]) > 0.05  # the effects are doing something
