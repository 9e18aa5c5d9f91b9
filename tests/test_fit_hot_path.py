"""The fit's hot path takes short cuts that must give the same bits as the long way: the
group's state derivative against each member's own, reading the fine grid against
interpolating it, the memoised grid rate against the median step."""

from __future__ import annotations

import numpy as np

from halfcar.calibration.alignment import simulate_aligned
from halfcar.roads.profiles import ParabolicBump
from halfcar.sim import effects_sim
from halfcar.sim.response import Response
from halfcar.sim.sensor_chain import grid_rate
from halfcar.vehicle.params import VehicleParams


def _batch(rng, n):
    return VehicleParams.stack([VehicleParams(kfs=1e5 * rng.uniform(0.5, 2.0),
                                              bf=5e3 * rng.uniform(0.5, 2.0),
                                              lr=1.4235 * rng.uniform(0.9, 1.1))
                                for _ in range(n)])


def test_a_linear_member_carries_the_state_derivative_it_would_compute_itself():
    rng = np.random.default_rng(4)
    batch = _batch(rng, 5)
    speeds = [2.0, 2.0, 3.0, 2.0, 3.0]  # two speed groups, wheelbases all different
    out = simulate_aligned(batch, ParabolicBump(), speeds, 4.0)
    for k, r in enumerate(out):
        own = Response(t=r.t, states=r.states, u=r.u, params=batch.unbatch(k))
        np.testing.assert_array_equal(r.state_derivative, own.state_derivative)


def test_observing_the_fine_grid_equals_interpolating_it():
    r = effects_sim.simulate_effects(None, ParabolicBump(), 2.0, ["coulomb_friction"],
                                     duration=3.0, rate=200.0)
    n = r.t.size - 7
    read = effects_sim.observe(r, r.t[:n])  # a prefix of the grid: read off
    interp = effects_sim.observe(r, r.t[1:n])  # the grid's points, not a prefix: interpolated
    for k in read:
        np.testing.assert_array_equal(read[k][1:], interp[k])
    np.testing.assert_array_equal(read["pitch"], r.pitch[0, :n])
    # reading the grid hands out copies: nothing a caller does reaches the response
    read["pitch"][:] = 99.0
    assert not np.any(r.pitch == 99.0)


def test_the_grid_rate_memo_is_the_median_step_and_sees_a_changed_grid():
    t = np.arange(1001) / 200.0
    for times in (t, t[:500], t[::2]):
        assert grid_rate(times) == float(1.0 / np.median(np.diff(times)))
        assert grid_rate(times) == float(1.0 / np.median(np.diff(times)))  # memoised
    t[1:] = t[1:] * 2.0  # the same memory, other times: computed again
    assert grid_rate(t) == float(1.0 / np.median(np.diff(t)))
    assert abs(grid_rate(t) - 100.0) < 1e-9
