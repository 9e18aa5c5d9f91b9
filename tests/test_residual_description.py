"""The residual described in physical terms (issue 18, item 5): band, amplitude, location,
channel, each recovered from a residual whose physics is known in closed form.

No diagnosis runs here: a fitted model is stood in for by the linear model at Table 3 (its
predictions are the linear simulation through the alignment), and the "measured" drive is
that prediction plus a residual written from the physics: a damped mode, a digressive damper
force, a bump-stop force at the axles, turned into body heave and pitch by the axle
geometry (m3 a = F_f + F_r, I3 alpha = lf F_f - lr F_r).
"""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from halfcar import VehicleParams
from halfcar.analysis import residual_description as rd
from halfcar.roads.profiles import ParabolicBump

RATE = 100.0
SPEED = 6.0
T_BUMP = 2.0


class _Model:
    """A stand-in for a FitResult: the linear model's channels, zero residual by itself."""

    def __init__(self, t):
        self.vehicle = VehicleParams()
        self.effects = []
        self.nuisance = [{"t_bump": T_BUMP, "speed_scale": 1.0}]
        self.noise = [{"accel_x": 0.02, "accel_z": 0.02, "gyro_y": 0.002}]
        self._zero = {c: np.zeros_like(t) for c in ("accel_x", "accel_z", "gyro_y")}

    def predictions(self, drives):
        return [dict(self._zero) for _ in drives]


def _drive(channels, t):
    return SimpleNamespace(t=t, channels=channels, speed=SPEED, name="synthetic",
                           noise_std=lambda: {"accel_x": 0.02, "accel_z": 0.02,
                                              "gyro_y": 0.002})


def _forces_to_channels(t, f_front, f_rear, v):
    """Body heave acceleration and pitch rate (gyro_y: + nose-down) from axle forces."""
    a = (f_front + f_rear) / float(v.m3)
    alpha = (float(v.lf) * f_front - float(v.lr) * f_rear) / float(v.I3)
    rate = np.concatenate([[0.0], np.cumsum(0.5 * (alpha[1:] + alpha[:-1]) * np.diff(t))])
    return {"accel_x": np.zeros_like(t), "accel_z": a, "gyro_y": -rate}


def _setup(duration=8.0):
    t = np.arange(0.0, duration, 1.0 / RATE)
    model = _Model(t)
    road = ParabolicBump()
    d, v = rd._suspension(_drive({}, t), model, road)
    return t, model, road, d, v


def test_a_damped_mode_is_fitted_at_its_frequency_and_damping():
    rng = np.random.default_rng(3)
    t = np.arange(0, 3.0, 1 / RATE)
    f, zeta = 3.0, 0.15
    wn = 2 * math.pi * f
    y = 0.4 * np.exp(-zeta * wn * t) * np.cos(wn * math.sqrt(1 - zeta**2) * t + 0.7)
    m = rd.fit_mode(t, y + rng.normal(0, 0.01, t.size))
    assert m["freq_hz"] == pytest.approx(f, rel=0.03)
    assert m["zeta"] == pytest.approx(zeta, abs=0.03)
    assert m["share"] > 0.9


def test_an_extra_mode_after_the_rear_axle_is_called_an_extra_resonance_in_accel_z():
    t, model, road, _, _ = _setup()
    cross = rd._crossings(_drive({}, t), model, road)
    f, zeta = 6.5, 0.1  # far from the body modes (~1.2-1.5 Hz) and the wheel hops
    wn = 2 * math.pi * f
    s = t - cross["front_on_s"]
    ring = np.where(s > 0, 1.5 * np.exp(-zeta * wn * s) * np.sin(wn * math.sqrt(1 - zeta**2)
                                                                  * s), 0.0)
    rng = np.random.default_rng(1)
    ch = {"accel_x": rng.normal(0, 0.02, t.size), "accel_z": ring + rng.normal(0, 0.02, t.size),
          "gyro_y": rng.normal(0, 0.002, t.size)}
    out = rd.describe_residual(_drive(ch, t), model, road)
    assert out["channel"]["channel"] == "accel_z" and out["channel"]["share"] > 0.9
    mode = out["band"]["mode"]
    assert mode["freq_hz"] == pytest.approx(f, rel=0.05)
    assert mode["zeta"] == pytest.approx(zeta, abs=0.04)
    assert mode["share"] > rd.MODE_MIN_SHARE
    assert out["band"]["model_mode"] is None and "extra resonance" in out["band"]["suggests"]
    assert out["location"]["nearest_axle"] == "front"
    assert any(f"resonance at {mode['freq_hz']:.2f} Hz" in line for line in out["text"])


def test_a_digressive_damper_reads_as_damping_that_falls_at_high_rates():
    t, model, road, d, v = _setup()
    veh = model.vehicle
    ff, fr = [], []
    for j, b in ((0, float(veh.bf)), (1, float(veh.br))):
        knee = 0.5 * float(np.max(np.abs(v[t >= T_BUMP - 0.1, j])))
        # the true damper's slope above the knee is 40 % of b: the model's b v is too much
        (ff if j == 0 else fr).append(-(1 - 0.4) * b * rd._hinge(v[:, j], knee))
    ch = _forces_to_channels(t, ff[0], fr[0], veh)
    out = rd.describe_residual(_drive(ch, t), model, road)
    amp = out["amplitude"]
    for axle in ("front", "rear"):
        a = amp["axles"][axle]
        assert a["r2"] > 0.9
        # 0.4 in truth; the regression sees the knee's spikes through 100 Hz samples (0.5)
        assert 0.3 < a["damping_ratio_above"] < 0.65
        assert a["stiffness_ratio_above"] == pytest.approx(1.0, abs=0.1)
    assert any("digressive" in s for s in amp["suggests"])
    assert not any("bump stop" in s for s in amp["suggests"])


def test_a_bump_stop_reads_as_stiffness_that_rises_in_compression():
    t, model, road, d, v = _setup()
    veh = model.vehicle
    forces = []
    for j, k in ((0, float(veh.kfs)), (1, float(veh.krs))):
        gap = 0.5 * float(np.max(d[t >= T_BUMP - 0.1, j]))
        forces.append(2.0 * k * np.maximum(d[:, j] - gap, 0.0))  # pushes the body up
    ch = _forces_to_channels(t, forces[0], forces[1], veh)
    out = rd.describe_residual(_drive(ch, t), model, road)
    for axle in ("front", "rear"):
        a = out["amplitude"]["axles"][axle]
        assert a["stiffness_ratio_above"] == pytest.approx(3.0, rel=0.1)
        assert a["damping_ratio_above"] == pytest.approx(1.0, abs=0.15)
    assert any("bump stop" in s for s in out["amplitude"]["suggests"])
    # it acts while the suspension is compressed (on both strokes about the peak)
    assert out["location"]["compressed_share"] > 0.9


def test_a_residual_of_noise_claims_no_mode_and_no_amplitude_dependence():
    t, model, road, _, _ = _setup()
    rng = np.random.default_rng(5)
    ch = {"accel_x": rng.normal(0, 0.02, t.size), "accel_z": rng.normal(0, 0.02, t.size),
          "gyro_y": rng.normal(0, 0.002, t.size)}
    out = rd.describe_residual(_drive(ch, t), model, road)
    assert "no single mode" in out["band"]["suggests"]
    assert out["amplitude"]["suggests"] == []
