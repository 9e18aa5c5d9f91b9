"""The model-aided filter (halfcar.estimation.model_filter): discretisation, physics, smoother.

Drives come from the solver (halfcar.sim.solver, blocked FOH recursion) and the IMU
synthesiser (halfcar.sim.imu); the filter has its own Van Loan discretisation of an
augmented model and its own measurement equations, so agreement is not by construction.
"""

from __future__ import annotations

import numpy as np
import pytest

from halfcar import simulate, synthesize_imu
from halfcar.estimation import Flags, make_estimator
from halfcar.estimation.model_filter import (
    BG,
    N_MODEL,
    ModelEstimator,
    ModelFilterConfig,
    _van_loan,
)
from halfcar.estimation.pitch_filter import PitchEstimator
from halfcar.sim.imu import PHONE_NOISE, ImuMount, ImuNoise
from halfcar.sim.solver import discretize_foh
from halfcar.vehicle.model import state_space
from halfcar.vehicle.params import VehicleParams

LEAD = 10.0
SPEED = 4.57 / 3.6


def _drive(noise=PHONE_NOISE, seed=0, rate=10.0, mount=None, vehicle=None):
    r = simulate(vehicle, speed=SPEED, x0=5.0 - LEAD * SPEED, duration=LEAD + 7.0, rate=1000)
    return synthesize_imu(r, rate, noise=noise, seed=seed, mount=mount)


def _rms_deg(a):
    return float(np.degrees(np.sqrt(np.mean(np.square(a)))))


def test_discretisation_matches_the_solver_and_an_exponential():
    est = ModelEstimator()
    for dt in (0.1, 0.0937, 0.004321, 0.55):
        F, Q, _ = est._discrete(dt)
        F_ref, Q_ref = _van_loan(est._Ac, est._Qc, dt)
        assert np.abs(F - F_ref).max() <= 1e-6 * np.abs(F_ref).max()
        # Q's sub-0.1 ms remainder is first order (Qc r): relative error ~ |A| r^2 / dt.
        assert np.abs(Q - Q_ref).max() <= 1e-5 * np.abs(Q_ref).max()
        # The vehicle block is the solver's zero-order part of its own discretisation.
        Phi, _, _ = discretize_foh(*state_space(VehicleParams()), dt)
        assert np.allclose(F[:8, :8], Phi[0], rtol=0, atol=1e-7 * np.abs(Phi).max())
        assert np.all(np.linalg.eigvalsh(Q) > -1e-15)


def test_noiseless_bump_drive_is_tracked_through_the_body_modes():
    imu, truth = _drive(noise=ImuNoise())
    out = ModelEstimator(config=ModelFilterConfig(speed=SPEED)).run(imu)
    m = truth.t > LEAD - 1
    peak = np.degrees(np.abs(truth.pitch_rep103[m]).max())
    assert peak > 0.5  # the bump pitches the body
    # The remaining error is the road prior meeting the bump (a Gaussian road, a sharp edge).
    assert _rms_deg(out.pitch[m] - truth.pitch_rep103[m]) < 0.04 * peak
    # Heave acceleration at the CoG against the solver's (gravity excluded).
    assert np.sqrt(np.mean((out.heave_acceleration - truth.heave_acceleration)[m] ** 2)) < 0.05


def test_phone_drive_beats_the_kinematic_filter_and_smoothing_helps():
    errs = {"model": [], "smooth": [], "kinematic": []}
    for seed in (11, 12):
        imu, truth = _drive(seed=seed)
        m = truth.t > LEAD - 1
        on = ModelEstimator(config=ModelFilterConfig(speed=SPEED)).run(imu)
        sm = ModelEstimator(config=ModelFilterConfig(speed=SPEED)).run(imu, smooth=True)
        kin = PitchEstimator().run(imu)
        errs["model"].append(_rms_deg(on.pitch[m] - truth.pitch_rep103[m]))
        errs["smooth"].append(_rms_deg(sm.pitch[m] - truth.pitch_rep103[m]))
        errs["kinematic"].append(_rms_deg(kin.pitch[m] - truth.pitch_rep103[m]))
        # The smoother uses more data: its variance is never larger.
        assert np.all(sm.pitch_var[m] <= on.pitch_var[m] * (1 + 1e-9))
        # Variances are honest: normalised squared error of order 1 (0.46 and 0.78 on these
        # seeds: the filter is up to 2x cautious, never over-confident; ~70 correlated
        # samples per drive leave the mean that much spread)
        nees = np.mean((on.pitch[m] - truth.pitch_rep103[m]) ** 2 / on.pitch_var[m])
        assert 0.3 < nees < 2.0
    mean = {k: float(np.mean(v)) for k, v in errs.items()}
    assert mean["model"] < 0.8 * mean["kinematic"], mean
    assert mean["smooth"] < mean["model"], mean


def test_gyro_bias_and_lever_arm():
    mount = ImuMount(position=(0.8, 0.0, 0.3))
    imu, truth = _drive(noise=ImuNoise(gyro_bias=(0.0, 0.004, 0.0)), mount=mount)
    out = ModelEstimator(mount=mount, config=ModelFilterConfig(speed=SPEED)).run(imu)
    assert out.states[-1, BG] == pytest.approx(0.004, abs=3e-4)
    m = truth.t > LEAD - 1
    # vertical_acceleration is at the IMU's position: the truth's, not the CoG's.
    err_imu = np.sqrt(np.mean((out.vertical_acceleration - truth.vertical_acceleration)[m] ** 2))
    err_cog = np.sqrt(np.mean((out.vertical_acceleration - truth.heave_acceleration)[m] ** 2))
    assert err_imu < 0.1 < err_cog


def test_rejects_bad_samples_without_touching_the_state():
    est = ModelEstimator()
    est.update(0.0, [0, 0, 9.81], [0, 0, 0])
    x = est.kf.x.copy()
    for t, a in ((0.0, [0, 0, 9.81]), (-0.1, [0, 0, 9.81]), (0.1, [np.nan, 0, 9.81])):
        e = est.update(t, a, [0, 0, 0])
        assert e.flags & Flags.REJECTED
    assert np.array_equal(est.kf.x, x)
    assert est.stats.duplicate == est.stats.out_of_order == est.stats.nonfinite == 1
    assert est.kf.x.shape == (N_MODEL, 1)


def test_a_clock_jump_back_re_anchors_and_a_new_speed_rebuilds_the_road_model():
    """A looped bag or a restarted driver: the stamps start again. The model filter keeps its
    state and goes on (it rejected every later sample before); a configured speed is used."""
    imu, _ = _drive(seed=2)
    est = ModelEstimator(VehicleParams(), ModelFilterConfig(speed=SPEED))
    first = [est.update(imu.t[i], imu.accel[i], imu.gyro[i]) for i in range(len(imu))]
    again = [est.update(imu.t[i], imu.accel[i], imu.gyro[i]) for i in range(len(imu))]
    assert est.stats.clock_resets == 1 and est.stats.out_of_order == 0
    assert again[0].flags & Flags.CLOCK_RESET
    assert not any(e.flags & Flags.REJECTED for e in again)
    # the second pass tracks the same drive as the first (the state carried over)
    p1 = np.array([e.pitch for e in first])[len(imu) // 2:]
    p2 = np.array([e.pitch for e in again])[len(imu) // 2:]
    assert _rms_deg(p2 - p1) < 0.05 * _rms_deg(p1) + 0.01
    est.set_config(ModelFilterConfig(speed=3 * SPEED))
    assert est.speed == pytest.approx(3 * SPEED)


def test_config_and_factory_refuse_bad_values():
    with pytest.raises(ValueError, match="road_slope_std"):
        ModelFilterConfig(road_slope_std=-1.0)
    with pytest.raises(ValueError, match="single vehicle"):
        ModelEstimator(VehicleParams(kfs=np.array([1e5, 2e5])))
    assert isinstance(make_estimator("kinematic"), PitchEstimator)
    assert isinstance(make_estimator("model", vehicle=VehicleParams()), ModelEstimator)
    with pytest.raises(ValueError, match="filter must be one of"):
        make_estimator("ukf")


def test_the_kinematic_filters_int_flags_are_its_flags():
    from halfcar.estimation import pitch_filter as pf

    for name in ("INITIALIZING", "ACCEL_DEWEIGHTED", "GAP", "CLOCK_RESET", "ORIENTATION_USED",
                 "STANDSTILL", "TILT_RESET", "ACCEL_REJECTED"):
        assert getattr(pf, f"_I_{name}") == int(getattr(Flags, name))
