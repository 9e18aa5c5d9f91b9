"""Anti-aliased decimation (halfcar.io.resample) on series with known spectra and bad stamps."""

import numpy as np
import pytest

from halfcar.io.resample import analysis_rate, antialias_filter, decimate_imu, decimate_uniform
from halfcar.sim.imu import ImuSeries
from halfcar.vehicle.params import VehicleParams


def _series(t, z, gyro=None):
    acc = np.column_stack([np.zeros_like(t), np.zeros_like(t), z])
    gyr = np.zeros((t.size, 3)) if gyro is None else gyro
    return ImuSeries(t, acc, gyr)


def _amplitude(t, y, f):
    """Least-squares amplitude of a tone of frequency ``f`` (with offset) in ``y``."""
    X = np.column_stack([np.cos(2 * np.pi * f * t), np.sin(2 * np.pi * f * t), np.ones_like(t)])
    c, *_ = np.linalg.lstsq(X, y, rcond=None)
    return float(np.hypot(c[0], c[1]))


def test_analysis_rate_is_five_times_the_wheel_hop():
    rate, why = analysis_rate(VehicleParams())
    # Table 3: wheel hop near 17.5 Hz -> ~88 Hz; the reason names the mode
    assert 80 < rate < 95
    assert "wheel hop" in why
    stiff = analysis_rate(VehicleParams(kft=2e6, krt=2e6))[0]
    assert stiff > rate * 1.3  # stiffer tyres -> faster hop -> higher rate


@pytest.mark.parametrize("f_in,q", [(400.0, 4), (395.0, 4), (300.0, 3), (200.0, 2)])
def test_tone_below_kept_tone_above_removed(f_in, q):
    t = np.arange(int(60 * f_in)) / f_in
    f_keep, f_kill = 12.0, 0.5 * f_in / q * 1.08  # inside the band; just above the new Nyquist
    z = 9.81 + 1.0 * np.sin(2 * np.pi * f_keep * t) + 1.0 * np.sin(2 * np.pi * f_kill * t + 0.3)
    res = decimate_imu(_series(t, z), vehicle=VehicleParams())
    rec = res.record
    assert rec.factor == q
    assert rec.output_rate == pytest.approx(f_in / q, rel=1e-6)
    assert rec.output_rate >= rec.target_rate * (1 - 1e-3)
    (seg,) = res.segments
    y = seg.accel[:, 2]
    inner = slice(200, -200)
    a_keep = _amplitude(seg.t[inner], y[inner], f_keep)
    assert abs(20 * np.log10(a_keep)) < 0.1  # kept within 0.1 dB
    # the removed tone aliases to out_rate - f_kill: look for it there
    alias = rec.output_rate - f_kill
    assert _amplitude(seg.t[inner], y[inner], alias) < 10 ** (-50 / 20)  # >= 50 dB down
    # zero phase: the kept tone has no delay
    phase_err = np.max(np.abs(y[inner] - 9.81 - np.sin(2 * np.pi * f_keep * seg.t[inner])))
    assert phase_err < 0.01
    # no edge ringing from gravity (odd-reflection padding)
    assert np.all(np.abs(y - 9.81) < 1.05 * 2)


def test_filter_response_meets_its_spec():
    for q in (2, 3, 4, 8):
        h = antialias_filter(q)
        w, H = __import__("scipy.signal").signal.freqz(h, worN=8192)
        f = w / np.pi  # fraction of the input Nyquist
        db = 20 * np.log10(np.abs(H) + 1e-300)
        assert np.max(np.abs(db[f <= 0.8 / q])) < 0.02
        assert np.max(db[f >= 1.0 / q]) < -59.0


def test_never_upsamples_and_says_so():
    t = np.arange(3000) / 59.0  # Sensor Logger-like 59 Hz
    res = decimate_imu(_series(t, 9.81 + np.sin(2 * np.pi * 3 * t)))
    assert res.record.factor == 1
    assert res.record.output_rate == pytest.approx(59.0)
    assert len(res.segments[0]) == t.size
    assert "never upsampled" in res.record.reason
    assert res.record.warnings and "below the model's analysis rate" in res.record.warnings[0]
    np.testing.assert_array_equal(res.segments[0].accel[:, 2], 9.81 + np.sin(2 * np.pi * 3 * t))


def test_gaps_split_and_are_never_interpolated():
    f_in = 400.0
    t1 = np.arange(4000) / f_in
    t2 = t1[-1] + 5.0 + np.arange(4000) / f_in  # a 5 s hole
    t3 = t2[-1] + 1e6 + np.arange(2000) / f_in  # and a 10^6 s one
    t = np.concatenate([t1, t2, t3])
    z = np.concatenate([np.full(4000, 9.0), np.full(4000, 11.0), np.full(2000, 10.0)])
    res = decimate_imu(_series(t, z))
    assert len(res.segments) == 3
    assert [round(g.length, 6) for g in res.record.gaps] == [5.0, 1e6]
    for seg, level in zip(res.segments, (9.0, 11.0, 10.0), strict=True):
        np.testing.assert_allclose(seg.accel[:, 2], level, atol=1e-9)  # no bleed across gaps
        assert np.ptp(np.diff(seg.t)) < 1e-9
    assert res.record.n_output == sum(len(s) for s in res.segments) == 1000 + 1000 + 500
    assert "3 segments" in res.record.describe()
    # max_gap only tightens the rule: a loose one (100 s) still splits at the 5 s hole
    loose = decimate_imu(_series(t, z), max_gap=100.0)
    assert [round(g.length, 6) for g in loose.record.gaps] == [5.0, 1e6]


def test_backward_and_duplicate_stamps_are_counted():
    t = np.arange(2000) / 100.0
    t = t.copy()
    t[[500, 501]] = t[[501, 500]]  # one swapped pair: one backward step
    t = np.insert(t, 1000, t[1000])  # one duplicate stamp
    z = np.sin(2 * np.pi * 2 * t) + 9.81
    res = decimate_imu(_series(t, z), rate=100.0)
    assert res.record.n_backward == 1
    assert res.record.n_duplicate == 1
    (seg,) = res.segments
    assert np.all(np.diff(seg.t) > 0)
    assert len(seg) == 2000
    assert "1 backward" in res.record.describe()


def test_jittered_stamps_are_regridded_then_decimated():
    rng = np.random.default_rng(1)
    f_in = 400.0
    nominal = np.arange(int(30 * f_in)) / f_in
    t = np.sort(nominal + rng.normal(0, 0.4 / f_in, nominal.size))
    f_keep = 8.0
    z = 9.81 + np.sin(2 * np.pi * f_keep * t)
    res = decimate_imu(_series(t, z), rate=100.0)
    assert res.record.regridded == [True]
    assert res.record.input_rate == pytest.approx(f_in, rel=1e-3)  # not the biased median
    assert res.record.output_rate == pytest.approx(100.0, rel=1e-3)
    (seg,) = res.segments
    assert np.ptp(np.diff(seg.t)) < 1e-9
    inner = slice(50, -50)
    err = seg.accel[inner, 2] - 9.81 - np.sin(2 * np.pi * f_keep * seg.t[inner])
    assert np.max(np.abs(err)) < 1e-2


def test_absent_gyro_stays_absent_and_input_untouched():
    t = np.arange(4000) / 400.0
    gyro = np.full((t.size, 3), np.nan)
    imu = _series(t, 9.81 + 0 * t, gyro)
    before = imu.accel.copy()
    res = decimate_imu(imu)
    assert np.all(np.isnan(res.segments[0].gyro))
    np.testing.assert_array_equal(imu.accel, before)


def test_decimate_uniform_linear_memory_shape():
    x = np.random.default_rng(0).normal(size=(100001, 3))
    y = decimate_uniform(x, 4)
    assert y.shape == (25001, 3)
