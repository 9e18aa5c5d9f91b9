"""The compiled kernels (halfcar.sim.compiled) agree with the numpy reference paths.

Random vehicles, roads and effects: the linear recursion (exact and hold paths, batches
and single runs, own speeds) and the effects integrator with every compiled force law,
each against the same call with the kernels switched off. Plus the fall-back: without
numba the numpy path runs and says so once.
"""

from __future__ import annotations

import logging
import sys

import numpy as np
import pytest

from halfcar.effects import get_effect
from halfcar.roads.profiles import ISO8608Road, ParabolicBump, Pothole, Ramp, RoundCushion
from halfcar.sim import compiled
from halfcar.sim.effects_sim import simulate_effects
from halfcar.sim.solver import simulate
from halfcar.vehicle.params import VehicleParams

pytestmark = pytest.mark.skipif(not compiled.enabled(), reason="numba not importable")

TOL = 1e-12


def _vehicles(rng, n):
    base = VehicleParams()
    if n == 1:
        return VehicleParams(**{k: float(v[0] * rng.uniform(0.7, 1.3))
                                for k, v in base.arrays(1).items()})
    return VehicleParams(**{k: v * rng.uniform(0.7, 1.3, n) for k, v in base.arrays(n).items()})


def _roads(rng):
    return [ParabolicBump(height_m=rng.uniform(0.02, 0.08), width=rng.uniform(0.2, 0.8)),
            Ramp(height_m=rng.uniform(0.02, 0.1), length=rng.uniform(0.2, 1.0)),
            RoundCushion(height_m=rng.uniform(0.03, 0.08)),
            Pothole(depth=rng.uniform(0.01, 0.05))]


def _worst(a, b):
    """Worst state's largest difference over that state's peak."""
    a, b = np.asarray(a), np.asarray(b)
    peak = np.max(np.abs(b), axis=(0, 1))
    return float(np.max(np.max(np.abs(a - b), axis=(0, 1)) / np.where(peak > 0, peak, 1.0)))


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("nb", [1, 7])
def test_linear_recursion_equals_the_lifted_products(seed, nb, monkeypatch):
    monkeypatch.setenv("HALFCAR_COMPILED_LINEAR", "1")
    rng = np.random.default_rng(seed)
    veh = _vehicles(rng, nb)
    for road in _roads(rng):
        speed = rng.uniform(1.0, 8.0)
        rate = float(rng.choice([200.0, 500.0, 1000.0]))
        fast = simulate(veh, road, speed, rate=rate)
        with compiled.disabled():
            ref = simulate(veh, road, speed, rate=rate)
        assert _worst(fast.states, ref.states) <= TOL, road


def test_sampled_road_and_oversampled_hold_agree(monkeypatch):
    monkeypatch.setenv("HALFCAR_COMPILED_LINEAR", "1")
    rng = np.random.default_rng(3)
    veh = _vehicles(rng, 4)
    road = ISO8608Road(road_class="B", seed=2)
    for oversample in (1, 4):
        fast = simulate(veh, road, 10.0, duration=3.0, rate=200.0, oversample=oversample)
        with compiled.disabled():
            ref = simulate(veh, road, 10.0, duration=3.0, rate=200.0, oversample=oversample)
        assert _worst(fast.states, ref.states) <= TOL


def test_the_kernel_is_the_step_recursion_it_replaces():
    """Against the plain per-step loop of the solver (an independent reference)."""
    from halfcar.sim.solver import _run_loop, discretize_foh
    from halfcar.vehicle.model import state_space

    rng = np.random.default_rng(5)
    veh = _vehicles(rng, 3)
    A, B = state_space(veh)
    Phi, G1, G2 = discretize_foh(A, B, 1e-3)
    u = rng.normal(0, 0.01, (3, 400, 2))
    s0 = rng.normal(0, 0.01, (3, 8))
    fast = compiled.linear_recursion(Phi, G1 - G2, G2, u, s0)
    w = u[:, :-1] @ np.swapaxes(G1 - G2, 1, 2) + u[:, 1:] @ np.swapaxes(G2, 1, 2)
    assert _worst(fast, _run_loop(Phi, w, s0)) <= TOL


COMPILED_SETS = [
    ["coulomb_friction"],
    ["damper_asymmetry"],
    ["progressive_spring"],
    ["wheel_liftoff"],
    ["coulomb_friction", "damper_asymmetry", "progressive_spring"],
    ["damper_asymmetry", "wheel_liftoff", "tire_damping", "braking_pitch"],
]


def _random_effect(rng, name, nb):
    e = get_effect(name)
    vals = {}
    for k, spec in type(e).parameters.items():
        if not spec.fit:
            continue
        lo = max(spec.lower, 0.3 * spec.default) if spec.default > 0 else spec.lower
        hi = min(spec.upper, 2.0 * spec.default) if spec.default > 0 else spec.upper
        vals[k] = rng.uniform(lo, hi, nb) if nb > 1 else float(rng.uniform(lo, hi))
    if name == "wheel_liftoff":  # lift off for sure on a tall bump
        vals["unload_factor"] = rng.uniform(2.0, 4.0, nb) if nb > 1 else 3.0
    if name == "progressive_spring" and rng.random() < 0.5:
        vals["bumpstop_k"] = rng.uniform(1e5, 1e6, nb) if nb > 1 else 5e5
        vals["bumpstop_gap"] = 0.005
    return get_effect(name, **vals)


@pytest.mark.parametrize("names", COMPILED_SETS, ids=["+".join(s) for s in COMPILED_SETS])
def test_effects_integrator_compiled_equals_numpy(names):
    rng = np.random.default_rng(len("".join(names)))
    nb = 5
    veh = _vehicles(rng, nb)
    effects = [_random_effect(rng, n, nb) for n in names]
    road = ParabolicBump(height_m=0.08 if "wheel_liftoff" in names else 0.04)
    speeds = rng.uniform(1.5, 6.0, nb)
    fast = simulate_effects(veh, road, speeds, effects, duration=4.0, rate=500.0)
    with compiled.disabled():
        ref = simulate_effects(veh, road, speeds, effects, duration=4.0, rate=500.0)
    assert np.max(np.abs(ref.force)) > 0  # the effects act
    assert _worst(fast.states, ref.states) <= TOL
    assert _worst(fast.force, ref.force) <= TOL


def test_a_single_vehicle_with_every_effect_agrees():
    every = [get_effect(n) for n in ("braking_pitch", "coulomb_friction", "damper_asymmetry",
                                     "progressive_spring", "sensor_offset", "sensor_tilt",
                                     "tire_damping", "tire_enveloping", "wheel_liftoff")]
    fast = simulate_effects(None, ParabolicBump(), effects=every, duration=5.0)
    with compiled.disabled():
        ref = simulate_effects(None, ParabolicBump(), effects=every, duration=5.0)
    assert _worst(fast.states, ref.states) <= TOL


def test_a_subclass_keeps_the_numpy_loop():
    """A subclass may change the force law: it is never matched to the compiled one."""
    from halfcar.effects.library import CoulombFriction

    class Doubled(CoulombFriction):
        name = "doubled_friction_test"

        def suspension_force(self, ctx, d, v):
            return 2.0 * super().suspension_force(ctx, d, v)

    doubled = simulate_effects(None, ParabolicBump(), effects=[Doubled()], duration=3.0)
    plain = simulate_effects(None, ParabolicBump(), effects=[CoulombFriction(
        force_front=200.0, force_rear=200.0)], duration=3.0)
    # twice the friction force is the plain law at twice the friction
    assert _worst(doubled.states, plain.states) <= 1e-9
    from halfcar.effects import Context

    ctx = Context(p={k: v[:, None] for k, v in VehicleParams().arrays(1).items()},
                  v=Doubled().bind(1))
    assert compiled.force_laws([(Doubled(), ctx)], 1) is None


def test_without_numba_the_numpy_path_runs_and_says_so_once(monkeypatch, caplog):
    monkeypatch.setitem(compiled._STATE, "kernels", None)
    monkeypatch.setitem(sys.modules, "halfcar.sim._numba_kernels", None)  # import fails
    with caplog.at_level(logging.WARNING, logger="halfcar.sim.compiled"):
        assert not compiled.enabled()
        r = simulate_effects(None, ParabolicBump(), effects=["coulomb_friction"], duration=2.0)
        assert not compiled.enabled()
    assert np.all(np.isfinite(r.states))
    lines = [rec for rec in caplog.records if "numba unavailable" in rec.getMessage()]
    assert len(lines) == 1


def test_linear_solves_alone_never_import_numba():
    """Importing numba costs more than small linear solves gain: only the effects
    integrator loads it; after that the linear recursion uses it too."""
    import subprocess

    code = ("import sys; from halfcar.sim.solver import simulate; simulate()\n"
            "print('BEFORE', 'numba' in sys.modules)\n"
            "from halfcar.sim.effects_sim import simulate_effects\n"
            "simulate_effects(None, None, effects=['coulomb_friction'], duration=2.0)\n"
            "from halfcar.sim import compiled; print('AFTER', compiled.loaded())\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert "BEFORE False" in out.stdout and "AFTER True" in out.stdout


@pytest.mark.parametrize("linear", ["0", "1"])
def test_linear_solves_give_the_same_bits_whatever_ran_before(linear):
    """The recursion is chosen by the batch and the switch alone (never by what the process
    loaded earlier): two fresh processes, one of which ran an effects simulation (numba
    loaded) first, give a linear batch bit for bit the same states."""
    import os
    import subprocess

    solve = ("from halfcar import VehicleParams; from halfcar.sim.solver import simulate\n"
             "import hashlib, numpy as np\n"
             "v = VehicleParams.stack([VehicleParams(bf=b) for b in (4000.0, 5000.0, 7000.0)])\n"
             "s = simulate(v, None, 3.0, rate=500.0).states\n"
             "print('HASH', hashlib.sha256(np.ascontiguousarray(s).tobytes()).hexdigest())\n")
    first = ("from halfcar.sim.effects_sim import simulate_effects\n"
             "simulate_effects(None, None, effects=['coulomb_friction'], duration=1.0)\n")
    env = dict(os.environ, HALFCAR_COMPILED_LINEAR=linear)
    hashes = []
    for code in (solve, first + solve):
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             timeout=120, env=env)
        assert out.returncode == 0, out.stderr
        hashes.append(next(ln for ln in out.stdout.splitlines() if ln.startswith("HASH")))
    assert hashes[0] == hashes[1]


@pytest.mark.parametrize("extra_degree", [0, 1])
def test_the_compiled_road_track_is_the_numpy_track(extra_degree):
    """Heights, per-step coefficients, kinks (step, remaining fraction, jump) and the
    piece-change corrections of one tyre's track: the same numbers, on every road family
    with kinks and curved pieces, at random rates, speeds and starts."""
    from halfcar.roads.profiles import CompositeRoad, FlatHump, Step
    from halfcar.sim.solver import _poly_track

    rng = np.random.default_rng(11 + extra_degree)
    roads = _roads(rng) + [Step(height_m=-0.05, at=0.7), FlatHump(),
                           CompositeRoad([ParabolicBump(start=0.5), Ramp(start=2.0)])]
    for road in roads:
        D = max(1, road.degree) + extra_degree
        rate = float(rng.choice([100.0, 400.0, 1000.0]))
        x0 = road.features[0][0] - rng.uniform(0.05, 1.0)
        x = x0 + rng.uniform(2.0, 9.0) * np.arange(int(4 * rate) + 1) / rate
        ref = _poly_track(road, x, D)
        got = compiled.poly_track(road, x, D)
        flat = [ref[0], ref[1], *ref[2], *ref[3]], [got[0], got[1], *got[2], *got[3]]
        assert ref[2][0].size > 0, road  # the track crosses a kink
        for a, b in zip(*flat, strict=True):
            assert a.shape == b.shape and a.dtype.kind == b.dtype.kind, road
            scale = np.max(np.abs(a)) if a.size else 0.0
            assert np.all(np.abs(a - b) <= 1e-12 * scale), road
