"""One settle time: the slowest mode of the car decays to a stated fraction (model.settle_time)."""

import math

import numpy as np
import pytest

from halfcar.roads.profiles import ParabolicBump
from halfcar.sim.solver import simulate
from halfcar.vehicle.model import REST_FRACTION, SETTLED_FRACTION, decay_rates, modes, settle_time
from halfcar.vehicle.params import VehicleParams


def _quarter_body(m=400.0, k=2.0e4, c=2.0e3):
    """A car whose body is one spring-mass-damper: a rigid, massless-axle limit is not
    available, so take very stiff tyres and light axles: the body heave is then a single
    degree of freedom on the suspension (front and rear identical and decoupled in pitch)."""
    lf = lr = 1.4
    return VehicleParams().replace(m1=1.0, m2=1.0, m3=2 * m, I3=2 * m * lf * lr, lf=lf, lr=lr,
                                   kfs=k, krs=k, bf=c, br=c, kft=1e10, krt=1e10)


@pytest.mark.parametrize("c", [2.0e3, 8.0e3])  # zeta 0.35 (underdamped), 1.41 (overdamped)
def test_single_dof_closed_form(c):
    m, k = 400.0, 2.0e4
    wn, zeta = math.sqrt(k / m), c / (2 * math.sqrt(k * m))
    # slowest decay of one spring-mass-damper: zeta wn, or the slow real root when overdamped
    sigma = zeta * wn if zeta < 1 else wn * (zeta - math.sqrt(zeta**2 - 1))
    expected = math.log(1 / 0.01) / sigma
    assert settle_time(_quarter_body(m, k, c), 0.01) == pytest.approx(expected, rel=1e-4)


def test_it_is_the_slowest_mode_and_scales_with_log_fraction():
    v = VehicleParams()
    md = modes(v)
    sigma = np.min(2 * np.pi * md.natural_hz * md.damping_ratio)  # all Table 3 modes underdamped
    assert settle_time(v, 0.05) == pytest.approx(math.log(20) / sigma, rel=1e-9)
    ratio = math.log(REST_FRACTION) / math.log(SETTLED_FRACTION)  # ln(1/f) scaling
    assert settle_time(v, REST_FRACTION) / settle_time(v, SETTLED_FRACTION) == pytest.approx(ratio)
    # less damping settles later; a batch gives one time per vehicle
    soft = v.replace(bf=2500.0, br=2500.0)
    both = settle_time(VehicleParams.stack([v, soft]))
    assert both.shape == (2,) and both[1] > both[0] == pytest.approx(settle_time(v))
    assert np.all(decay_rates(v) > 0)


def test_the_free_response_has_decayed_by_then():
    """Once the rear tyre has left the bump the body moves freely: 'settle_time(f)' later its
    swing is f times the swing it started with (both modes of the body decay at ~1.9 1/s)."""
    v, road, speed = VehicleParams(), ParabolicBump(), 2.0
    t_set = settle_time(v, 0.01)
    r = simulate(v, road, speed, duration=14.0, rate=500.0)
    off = float(r.t[np.argmax(r.u[0, :, 1] > 0)]) + road.width / speed  # rear tyre leaves
    x3 = np.abs(r.states[0, :, 2])
    cycle = 1.0 / float(modes(v).natural_hz[0, 0])  # one period of the slowest mode

    def swing(t0):
        return x3[(r.t >= t0) & (r.t < t0 + cycle)].max()

    ratio = swing(off + t_set) / swing(off)
    assert 0.005 < ratio < 0.015, ratio


def test_bad_fraction_and_undamped_car_are_refused():
    with pytest.raises(ValueError, match="fraction"):
        settle_time(VehicleParams(), 1.5)
    with pytest.raises(ValueError, match="never settles"):
        settle_time(VehicleParams().replace(bf=0.0, br=0.0))
