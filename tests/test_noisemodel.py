"""Coloured background noise: a rough ISO 8608 road under the bump, as an AR noise model.

The drive comes from the independent generator (tests/indep) over a class C road written
apart (tests/roadgen.RoughRoad: its own ISO 8608 realisation) with the paper's bump on top,
through a real rosbag2; the model knows only the bump. No effect: the roughness is the only
thing the model lacks.
"""

import numpy as np
import pytest
import scipy.signal
from indep import CHAINS, Car, Effects, integrate, measure
from indep.writer import write_bag
from roadgen import ParabolaBump, RoughRoad

from halfcar.calibration.fit import calibrate
from halfcar.calibration.measured_drive import FitError, drive_from_imu
from halfcar.calibration.noise_model import (
    ARNoise,
    coloured_drives,
    estimate_noise,
    fit_ar,
    quiet_mask,
)
from halfcar.io.bag_read import read_imu
from halfcar.io.scenario import DEFAULT_NUISANCE
from halfcar.roads.profiles import ParabolicBump
from halfcar.vehicle.params import VehicleParams

SPEED = 5.0
START = VehicleParams().replace(kfs=110_000.0, bf=4_500.0)
BUMP = ParabolicBump(start=20.0)
#: the phone's 40 Hz low-pass is unknown to the model: fitted (whitening weighs the wheel-hop
#: band, where its phase lag would otherwise pull the damping down by ~13 %)
NUISANCE = (*DEFAULT_NUISANCE, "sensor_cutoff")


@pytest.fixture(scope="module")
def rough_drive(tmp_path_factory):
    road = RoughRoad("C", seed=3, on_top=ParabolaBump(start=20.0))
    m = integrate(Car(), Effects(), road, speed=SPEED, t_bump=3.0, duration=10.0, rtol=1e-8,
                  atol=1e-10)
    s = measure(m, Effects(), CHAINS["phone100_lpf40"], seed=3)
    bag = write_bag(tmp_path_factory.mktemp("rough") / "bag", s)
    return drive_from_imu(read_imu(bag), SPEED, name="class C")


@pytest.fixture(scope="module")
def fits(rough_drive):
    white = calibrate(rough_drive, START, BUMP, ["kfs", "bf"], nuisance=NUISANCE)
    coloured = calibrate(rough_drive, START, BUMP, ["kfs", "bf"], noise="coloured",
                         nuisance=NUISANCE)
    return white, coloured


def test_ar_model_whitens_its_own_process_and_back():
    rng = np.random.default_rng(0)
    e = rng.normal(0, 0.5, 20_000)
    x = scipy.signal.lfilter([1.0], [1.0, -1.5, 0.7], e)  # AR(2): phi = (1.5, -0.7)
    m = fit_ar([x[:9000], x[9000:]])
    assert m.order == 2
    assert m.phi == pytest.approx((1.5, -0.7), abs=0.02)
    assert m.sigma == pytest.approx(0.5, rel=0.03)
    w = m.whiten(x)
    assert np.std(w[10:]) == pytest.approx(1.0, rel=0.03)
    assert abs(np.corrcoef(w[1:], w[:-1])[0, 1]) < 0.03  # white
    assert np.allclose(m.colour(w), x)
    # the stationary std of AR(2): sigma^2 (1 - phi2) / ((1 + phi2)((1 - phi2)^2 - phi1^2))
    p1, p2 = m.phi
    var = m.sigma**2 * (1 - p2) / ((1 + p2) * ((1 - p2) ** 2 - p1**2))
    assert m.marginal_std == pytest.approx(np.sqrt(var), rel=1e-3)
    # white noise is order 0
    assert fit_ar([rng.normal(size=5000)]).order == 0
    with pytest.raises(ValueError, match="sigma"):
        ARNoise((0.5,), 0.0)


def test_quiet_stretches_leave_the_bump_out():
    t = np.arange(0, 10, 0.01)
    q = quiet_mask(t, 3.0, 1.0)
    assert not q[(t > 2.8) & (t < 6.0)].any() and q[t < 2.6].all() and q[t > 6.1].all()
    r = np.where(q, np.random.default_rng(1).normal(0, 0.1, t.size), 5.0)  # a huge misfit
    m = estimate_noise({"accel_z": r}, q)["accel_z"]
    assert m.marginal_std == pytest.approx(0.1, rel=0.1)  # learned from the quiet part only


def test_rough_road_white_weights_read_the_background_as_misfit(fits):
    white, _ = fits
    assert white.s2 > 10
    assert white.noise_model == [{}]


def test_rough_road_fits_to_noise_once_the_background_is_coloured(fits, rough_drive):
    white, coloured = fits
    assert 0.7 < coloured.s2 < 1.3
    nm = coloured.noise_model[0]
    assert set(nm) == set(rough_drive.channels)
    assert nm["accel_z"].order >= 4  # the body and wheel-hop resonances
    assert nm["accel_z"].marginal_std > 2 * nm["accel_z"].sigma  # strongly coloured
    e = coloured.estimates
    # tolerances that hold over five road realisations (seeds 2-6: kfs -18 .. +34 %, its
    # standard error ~12 %, the body mode being where the background is; bf -17 .. +2 %)
    assert e["kfs"] == pytest.approx(100_000, rel=0.35)
    assert e["bf"] == pytest.approx(5_000, rel=0.2)
    # white weights miss the damping by far more
    assert abs(white.estimates["bf"] - 5_000) > 2 * abs(e["bf"] - 5_000)
    assert e["t_bump[0]"] == pytest.approx(3.0, abs=0.02)
    # the likelihood is the innovations': BIC much better than the white fit's
    assert coloured.bic() < white.bic() - 1000
    assert coloured.to_dict()["noise_model"][0]["accel_z"]["order"] == nm["accel_z"].order


def test_the_noise_model_rides_on_the_drive_and_is_held(fits, rough_drive):
    white, coloured = fits
    drives = coloured_drives(white)
    assert drives[0].noise_model is not None and rough_drive.noise_model is None
    assert drives[0].window(1.0, 9.0).noise_model is drives[0].noise_model
    assert set(drives[0].with_channels(["accel_z"]).noise_model) == {"accel_z"}
    # a later fit on these drives keeps the model fixed (no re-estimate, no reweight)
    again = calibrate(drives, START, BUMP, ["kfs", "bf"], nuisance=NUISANCE)
    assert again.noise_model[0] is not None
    assert again.noise_model[0]["accel_z"] is drives[0].noise_model["accel_z"]
    with pytest.raises(FitError, match="noise"):
        calibrate(rough_drive, START, BUMP, ["kfs"], noise="pink")


def test_innovations_and_cli_options(fits, rough_drive):
    import argparse

    from halfcar.calibration.noise_model import innovation_scale, innovations
    from halfcar.cli._drives import add_roadfit_arguments, roadfit_options
    from halfcar.io.scenario import Scenario
    from halfcar.roads.profiles import UnknownRoad

    white, _ = fits
    d = coloured_drives(white)[0]
    r = np.random.default_rng(2).normal(size=d.t.size)
    assert np.array_equal(innovations(rough_drive, "accel_z", r), r)  # white: as it is
    m = d.noise_model["accel_z"]
    assert np.allclose(innovations(d, "accel_z", m.colour(r)), r * m.sigma)
    assert innovation_scale(d, "accel_z", 0.3) == m.sigma
    assert innovation_scale(rough_drive, "accel_z", 0.3) == 0.3

    p = argparse.ArgumentParser()
    add_roadfit_arguments(p)
    sc = Scenario(road=ParabolicBump(height_m=0.04, width=0.4, start=5.0))
    new, kw = roadfit_options(p.parse_args(["--fit-road", "--noise", "coloured"]), sc)
    assert kw == {"noise": "coloured"}
    assert isinstance(new.road, UnknownRoad) and not isinstance(sc.road, UnknownRoad)
    assert (new.road.height_m, new.road.length, new.road.start) == pytest.approx((0.04, 0.4, 5))
    same, kw = roadfit_options(p.parse_args([]), sc)
    assert same is sc and kw == {"noise": "white"}
