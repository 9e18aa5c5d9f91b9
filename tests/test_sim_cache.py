"""The simulation cache (alignment.SIM_CACHE): a parameter set simulated once is handed back,
equal and read-only; any change of vehicle, effect value, speed, start, duration, rate or
road simulates again."""

from __future__ import annotations

import numpy as np
import pytest

from halfcar.calibration import alignment
from halfcar.effects import get_effect
from halfcar.roads.profiles import ParabolicBump
from halfcar.sim import effects_sim as nonlinear
from halfcar.vehicle.params import VehicleParams


@pytest.fixture
def counted(monkeypatch):
    alignment.SIM_CACHE.clear()
    calls = []
    real = nonlinear.simulate_effects

    def spy(*a, **k):
        calls.append(1)
        return real(*a, **k)
    monkeypatch.setattr(nonlinear, "simulate_effects", spy)
    yield calls
    alignment.SIM_CACHE.clear()


def _group(kf=1.0, force=150.0, speed=2.0):
    v = VehicleParams()
    return (v.replace(kfs=v.kfs * kf), [get_effect("coulomb_friction", force_front=force)], speed)


def test_a_repeated_parameter_set_is_simulated_once(counted):
    road = ParabolicBump()
    first = alignment.simulate_effect_groups([_group()], road, 3.0)[0]
    again = alignment.simulate_effect_groups([_group()], road, 3.0)[0]
    assert len(counted) == 1
    np.testing.assert_array_equal(again.states, first.states)
    assert not again.states.flags.writeable  # nobody can alter what another caller gets
    # the member not seen yet is simulated alone; the seen one comes from the cache
    both = alignment.simulate_effect_groups([_group(), _group(kf=1.1)], road, 3.0)
    assert len(counted) == 2
    fresh = nonlinear.simulate_effects(_group(kf=1.1)[0], road, 2.0, _group()[1],
                                       duration=3.0, rate=alignment.SIM_RATE,
                                       x0=road.start - 2.0 * alignment.T_REF)
    np.testing.assert_allclose(both[1].states, fresh.states, rtol=0, atol=1e-15)


@pytest.mark.parametrize("change", ["vehicle", "effect", "speed", "duration", "rate", "road",
                                    "t_ref"])
def test_any_change_simulates_again(counted, change):
    road = ParabolicBump()
    alignment.simulate_effect_groups([_group()], road, 3.0)
    g = {"vehicle": _group(kf=1.0 + 1e-9), "effect": _group(force=150.0 + 1e-9),
         "speed": _group(speed=2.0 + 1e-9)}.get(change, _group())
    kw = {"duration": 3.0 + (1e-9 if change == "duration" else 0.0),
          "rate": alignment.SIM_RATE * (2 if change == "rate" else 1),
          "t_ref": alignment.T_REF + (0.1 if change == "t_ref" else 0.0)}
    r = ParabolicBump(height_m=0.041) if change == "road" else road
    alignment.simulate_effect_groups([g], r, kw.pop("duration"), **kw)
    assert len(counted) == 2


def test_the_linear_path_is_cached_too(monkeypatch):
    alignment.SIM_CACHE.clear()
    calls = []
    real = alignment.simulate_road

    def spy(*a, **k):
        calls.append(1)
        return real(*a, **k)
    monkeypatch.setattr(alignment, "simulate_road", spy)
    v = VehicleParams()
    batch = VehicleParams.stack([v, v.replace(bf=v.bf * 1.2)])
    a = alignment.simulate_aligned(batch, ParabolicBump(), [2.0, 2.0], 3.0)
    b = alignment.simulate_aligned(v.replace(bf=v.bf * 1.2), ParabolicBump(), [2.0], 3.0)
    assert len(calls) == 1
    np.testing.assert_array_equal(a[1].states, b[0].states)
    alignment.SIM_CACHE.clear()


def test_switched_off_it_keeps_nothing():
    c = alignment._ResponseCache(max_mb=0)
    key = c.key(VehicleParams(), (), 2.0, 0.5, 3.0, 500.0, ParabolicBump())
    c.put(key, alignment.simulate_aligned(VehicleParams(), ParabolicBump(), [2.0], 3.0)[0])
    assert c.get(key) is None
