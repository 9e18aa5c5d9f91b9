"""compare: MATLAB-style fit %, residual whiteness, phases and the generated summary."""

import json
import math

import numpy as np
import pytest

from halfcar import ParabolicBump, VehicleParams, simulate
from halfcar.analysis.compare import (
    autocorrelation,
    compare,
    cross_correlation,
    fit_percent,
    ljung_box_pvalue,
    mode_table,
    phase_windows,
    write_report,
)
from halfcar.calibration.measured_drive import drive_from_imu
from halfcar.sim.imu import PHONE_NOISE, synthesize_imu
from halfcar.sim.solver import DEFAULT_SPEED

TRUTH = VehicleParams()
ROAD = ParabolicBump()


@pytest.fixture(scope="module")
def drive_and_truth():
    r = simulate(TRUTH, ROAD, DEFAULT_SPEED, duration=10.0, x0=ROAD.start - 2.0 * DEFAULT_SPEED)
    imu, tr = synthesize_imu(r, 10.0, noise=PHONE_NOISE, seed=31)
    return drive_from_imu(imu, DEFAULT_SPEED), tr


@pytest.fixture(scope="module")
def true_model(drive_and_truth):
    return compare(drive_and_truth[0], TRUTH, ROAD)


@pytest.fixture(scope="module")
def underdamped_model(drive_and_truth):
    return compare(drive_and_truth[0], TRUTH.replace(bf=2000, br=2000), ROAD)


def test_fit_percent_definition():
    y = np.sin(np.linspace(0, 10, 200))
    assert fit_percent(y, y) == 100.0
    assert fit_percent(y, np.full_like(y, y.mean())) == pytest.approx(0.0, abs=1e-12)
    yhat = y + 0.1
    expected = 100 * (1 - 0.1 * math.sqrt(y.size) / np.sqrt(np.sum((y - y.mean()) ** 2)))
    assert fit_percent(y, yhat) == pytest.approx(expected)


def test_ljung_box_equals_statsmodels_to_the_bit_and_rejects_a_coloured_residual():
    """The in-house Ljung-Box (kept to spare statsmodels' import) is statsmodels' exactly."""
    from statsmodels.stats.diagnostic import acorr_ljungbox

    rng = np.random.default_rng(7)
    for i in range(200):
        n = int(rng.integers(6, 2000))
        x = rng.standard_normal(n) * rng.uniform(1e-3, 10.0)
        if i % 2:
            x = np.cumsum(x)  # strongly coloured: p ~ 0
        lags = min(20, max(1, n // 5))
        ref = float(acorr_ljungbox(x - x.mean(), lags=[lags])["lb_pvalue"].iloc[0])
        assert ljung_box_pvalue(x - x.mean(), lags) == ref, (i, n)
    white = rng.standard_normal(500)
    assert ljung_box_pvalue(white, 20) > 0.01
    assert ljung_box_pvalue(np.cumsum(white), 20) < 1e-6


def test_correlation_estimators():
    rng = np.random.default_rng(0)
    e = rng.normal(size=2000)
    lags, r = autocorrelation(e, 20)
    assert r[0] == pytest.approx(1.0) and np.all(np.abs(r[1:]) < 2.58 / math.sqrt(2000) * 1.5)
    w = 2 * np.pi * 0.05
    _, rs = autocorrelation(np.sin(w * np.arange(4000)), 10)
    assert np.allclose(rs, np.cos(w * np.arange(11)), atol=0.01)
    u = rng.normal(size=500)
    e2 = np.concatenate([[0, 0, 0], u[:-3]])  # residual = input delayed by 3 samples
    lags, rx = cross_correlation(e2, u, 6)
    assert lags[np.argmax(rx)] == 3 and rx.max() > 0.95


def test_perfect_model_reaches_the_noise_limited_fit(true_model, drive_and_truth):
    drive, tr = drive_and_truth
    true_noise = {"accel_x": PHONE_NOISE.accel_std, "accel_z": PHONE_NOISE.accel_std,
                  "gyro_y": PHONE_NOISE.gyro_std}
    for c, m in true_model.channels.items():
        y = drive.channels[c]
        limit = 100 * (1 - true_noise[c] * math.sqrt(y.size) / np.linalg.norm(y - y.mean()))
        assert abs(m["fit_percent"] - limit) < 3.0, (c, m["fit_percent"], limit)
        # the noise estimate from the quiet phases is close to the true std
        assert m["noise_std"] == pytest.approx(true_noise[c], rel=0.3)
    assert true_model.nuisance["t_bump"] == pytest.approx(2.0, abs=0.01)


def test_whiteness_passes_for_the_true_model_and_fails_for_a_wrong_one(true_model,
                                                                     underdamped_model):
    assert true_model.whiteness["white"]
    assert "white noise" in true_model.summary[1]
    assert not underdamped_model.whiteness["white"]
    assert underdamped_model.channels["accel_z"]["fit_percent"] < \
        true_model.channels["accel_z"]["fit_percent"] - 10


def test_summary_of_an_underdamped_model_says_it_rings_too_long(underdamped_model):
    text = " ".join(underdamped_model.summary)
    assert "rings too long" in text
    assert "overestimates the accel z peak" in text
    # the dominant residual frequency is near one of the model's body modes
    f = max(m["spectrum"]["peak_hz"] for m in underdamped_model.channels.values())
    body = [m["damped_hz"] for m in underdamped_model.modes if m["name"].startswith("body")]
    assert min(abs(f - b) for b in body) < 0.4


def test_phases_follow_bump_time_speed_and_wheelbase(true_model):
    L = float(TRUTH.wheelbase)
    v = DEFAULT_SPEED * true_model.nuisance["speed_scale"]
    P = true_model.phases
    tb = true_model.nuisance["t_bump"]
    assert P["front-axle event"]["start_s"] == pytest.approx(tb)
    assert P["rear-axle event"]["start_s"] - P["front-axle event"]["start_s"] == \
        pytest.approx(L / v)
    assert sum(p["n_samples"] for p in P.values()) == true_model.t.size
    assert sum(p["error_share"] for p in P.values()) == pytest.approx(1.0)
    w = phase_windows(1.0, 2.0, 3.0, 0.4, 0.8, 10)
    assert w["free decay"][0] == pytest.approx(1.0 + 1.5 + 0.2 + 0.8)


def test_mode_table_names_body_and_wheel_modes():
    names = [m["name"] for m in mode_table(TRUTH)]
    assert sorted(names) == sorted(["body heave", "body pitch", "front wheel hop",
                                    "rear wheel hop"])
    hz = [m["damped_hz"] for m in mode_table(TRUTH)]
    assert hz == sorted(hz) and hz[1] < 3 < hz[2]  # two body modes, two wheel-hop modes


def test_report_files_are_written_and_json_parses(underdamped_model, tmp_path):
    paths = write_report(underdamped_model, tmp_path)
    d = json.loads(paths["json"].read_text())
    assert d["summary"] == underdamped_model.summary
    assert set(d["channels"]) == {"accel_x", "accel_z", "gyro_y"}
    md = paths["markdown"].read_text()
    assert "Errors per phase" in md and "compare_overlay.png" in md
    for p in paths["images"]:
        assert p.stat().st_size > 5000 and p.read_bytes()[:4] == b"\x89PNG"
