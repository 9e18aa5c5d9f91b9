"""``halfcar estimate BAG``: the estimator offline on a bundled bag, against its truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from halfcar.cli import main
from halfcar.estimation import ModelEstimator, ModelFilterConfig, PitchEstimator
from halfcar.io import bag_read, bag_write, series

BAGS = Path(__file__).resolve().parents[1] / "bags"
BAG = BAGS / "suv_bump_4p6kmh"
pytestmark = pytest.mark.skipif(not BAG.exists(), reason="bundled bags not present")


def test_model_filter_csv_matches_the_core_and_the_truth(tmp_path, capsys):
    out = tmp_path / "est.csv"
    assert main(["estimate", str(BAG), "-o", str(out), "--scenario",
                 str(BAGS / "suv_bump_4p6kmh.scenario.yaml")]) == 0
    err = capsys.readouterr().err
    assert "pitch RMS" in err and out.exists() and out.with_suffix(".png").exists()
    df = pd.read_csv(out)
    imu = bag_read.read_imu(BAG)
    assert len(df) == len(imu)
    # The same samples through the core give the same numbers (the CLI adds nothing).
    ref = ModelEstimator(config=ModelFilterConfig(speed=1.2694444444444446)).run(imu)
    np.testing.assert_allclose(df["pitch_rep103_rad"], ref.pitch, rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(df["travel_front_m"], ref.travel[:, 0], rtol=1e-7, atol=1e-12)
    # ... and against the bag's ground truth (the drive starts at the bump: no lead-in).
    truth = bag_read.read_truth(BAG)
    e = np.degrees(df["pitch_rep103_rad"].to_numpy() - np.interp(imu.t, truth.t,
                                                                  truth.pitch_rep103))
    assert np.sqrt(np.mean(e ** 2)) < 0.15
    assert {"road_front_m", "road_rear_var", "heave_acc_cog_m_s2", "flags"} <= set(df.columns)


def test_existing_output_is_refused_then_forced(tmp_path, capsys):
    out = tmp_path / "est.csv"
    out.write_text("keep me")
    assert main(["estimate", str(BAG), "-o", str(out), "--filter", "kinematic"]) == 2
    err = capsys.readouterr().err
    assert "exists" in err and "use --force" in err
    assert out.read_text() == "keep me"
    # never inside an input, --force or not (the bag folder is an input)
    inside = tmp_path / "bagcopy"
    import shutil

    shutil.copytree(BAG, inside)
    assert main(["estimate", str(inside), "-o", str(inside / "est.csv"), "--force"]) == 2
    assert "input" in capsys.readouterr().err and not (inside / "est.csv").exists()
    assert main(["estimate", str(BAG), "-o", str(out), "--filter", "kinematic", "--smooth",
                 "--force", "--no-plot", "--no-calibrate"]) == 0
    df = pd.read_csv(out)
    ref = PitchEstimator().run(bag_read.read_imu(BAG), smooth=True)
    np.testing.assert_allclose(df["pitch_rep103_rad"], ref.pitch, rtol=1e-7, atol=1e-12)
    assert not out.with_suffix(".png").exists()


def test_bad_output_name_and_missing_bag(tmp_path, capsys):
    assert main(["estimate", str(BAG), "-o", str(tmp_path / "est.txt")]) == 2
    assert "ending in .csv" in capsys.readouterr().err
    assert main(["estimate", str(tmp_path / "nope")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_an_accelerometer_only_bag_is_refused_with_one_line(tmp_path, capsys):
    """REP-145: a bag whose Imu has no gyro (covariance -1) -- both filters need it."""
    imu = bag_read.read_imu(BAG)
    meta = {"time_offset_ns": imu.meta["time_offset_ns"]}
    acc_only = series.make_imu_series(imu.t, imu.accel, None, None, imu.frame_id, meta)
    bag = bag_write.write_imu_bag(tmp_path / "acc_only", acc_only)
    out = tmp_path / "est.csv"
    assert main(["estimate", str(bag), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "no gyro" in err and "Traceback" not in err
    assert not out.exists()


def test_a_tilted_phone_is_levelled_and_a_car_it_does_not_know_is_reported(tmp_path, capsys):
    """Independent drives (tests/indep) written as bags: ``halfcar estimate`` levels a phone
    tilted 2 deg / 3 deg in its holder from gravity (it did not: 2.6 deg RMS), and says where
    the model does not explain a stiffer car's drive."""
    from estimator_drives import make_drive, rms_deg
    from indep.car import Car

    d = make_drive("tilted", mount_rpy=(np.radians(2.0), np.radians(3.0), 0.0))
    bag = bag_write.write_imu_bag(tmp_path / "tilted", series.make_imu_series(
        d.t, d.accel, d.gyro, None, "phone", {"time_offset_ns": 0}))
    out = tmp_path / "tilted.csv"
    assert main(["estimate", str(bag), "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert "mount roll 2." in err and "+-" in err
    df = pd.read_csv(out)
    m = d.t > 2.0
    assert rms_deg(df["pitch_rep103_rad"], d.pitch, m) < 0.06
    out2 = tmp_path / "raw.csv"
    assert main(["estimate", str(bag), "-o", str(out2), "--no-calibrate"]) == 0
    assert rms_deg(pd.read_csv(out2)["pitch_rep103_rad"], d.pitch, m) > 1.0
    # --mount-rpy overrides the levelling
    out3 = tmp_path / "given.csv"
    assert main(["estimate", str(bag), "-o", str(out3), "--mount-rpy", "2", "3", "0"]) == 0
    assert "from --mount-rpy" in capsys.readouterr().err

    d = make_drive("stiffer car", car=Car().with_(kfs=2e5, krs=4e5, bf=2500.0, br=2500.0))
    bag = bag_write.write_imu_bag(tmp_path / "stiff", series.make_imu_series(
        d.t, d.accel, d.gyro, None, "phone", {"time_offset_ns": 0}))
    assert main(["estimate", str(bag), "-o", str(tmp_path / "stiff.csv")]) == 0
    assert "THE MODEL DISAGREES" in capsys.readouterr().err
    flags = pd.read_csv(tmp_path / "stiff.csv")["flags"].to_numpy()
    assert np.any(flags & 4096)  # Flags.FALLBACK rows


def test_sensor_lowpass_and_measured_noise_reach_the_filter(tmp_path, capsys):
    out = tmp_path / "est.csv"
    assert main(["estimate", str(BAG), "-o", str(out), "--sensor-lowpass", "-5"]) == 2
    assert "--sensor-lowpass" in capsys.readouterr().err and not out.exists()
    assert main(["estimate", str(BAG), "-o", str(out), "--filter", "model", "--no-plot",
                 "--no-calibrate", "--sensor-lowpass", "20", "--measure-noise"]) == 0
    err = capsys.readouterr().err
    assert "sensor noise measured" in err
    from halfcar.estimation import calibrate_mount, lowpass_delay

    imu = bag_read.read_imu(BAG)
    noise = calibrate_mount(imu, forward="x").measured_noise()
    ref = ModelEstimator(config=ModelFilterConfig(**noise, sensor_delay=lowpass_delay(20.0))
                         ).run(imu)
    np.testing.assert_allclose(pd.read_csv(out)["pitch_rep103_rad"], ref.pitch, rtol=1e-7,
                               atol=1e-12)
    # The delay is in the filter: without it the numbers differ.
    plain = ModelEstimator(config=ModelFilterConfig(**noise)).run(imu)
    assert np.abs(plain.pitch - ref.pitch).max() > 1e-6


def test_the_lever_arm_is_given_or_estimated_and_reported(tmp_path, capsys):
    out = tmp_path / "est.csv"
    assert main(["estimate", str(BAG), "-o", str(out), "--position", "0", "nan", "0"]) == 2
    assert "--position" in capsys.readouterr().err and not out.exists()
    assert main(["estimate", str(BAG), "-o", str(out), "--filter", "model", "--no-plot",
                 "--no-calibrate", "--estimate-lever-arm", "--position", "0.5", "0", "0.2"]) == 0
    assert "lever arm from --position: 0.5 0 0.2 m" in capsys.readouterr().err
    ref = ModelEstimator(config=ModelFilterConfig(), position=(0.5, 0.0, 0.2)).run(
        bag_read.read_imu(BAG))
    np.testing.assert_allclose(pd.read_csv(out)["pitch_rep103_rad"], ref.pitch, rtol=1e-7,
                               atol=1e-12)


def _braking_bag(tmp_path, rate, speed_rate=None):
    """The independent generator's 1 m/s^2 braking to a stop (tests/indep) as a bag: the
    phone's IMU and, with ``speed_rate`` (Hz), the car's speed on /speed sampled that often."""
    from estimator_drives import make_drive
    from indep.effects import Effects

    d = make_drive("braking", rate=rate, effects=Effects(decel=1.0))
    imu = series.make_imu_series(d.t, d.accel, d.gyro, None, "phone", {"time_offset_ns": 0})
    extra = None
    if speed_rate is not None:
        ts = np.arange(d.t[0], d.t[-1] + 1.0 / speed_rate, 1.0 / speed_rate)
        v0 = d.meta["motion"].meta["v0"]
        extra = {"/speed": series.SpeedSeries(ts, np.maximum(v0 - d.effects.decel * ts, 0.0),
                                              "base_link", {"time_offset_ns": 0})}
    name = f"braking{int(rate)}" + ("" if speed_rate is None else f"_v{speed_rate:g}")
    return d, bag_write.write_imu_bag(tmp_path / name, imu, extra=extra)


@pytest.mark.parametrize("rate", [10.0, 100.0])
def test_a_braking_drive_follows_the_bags_speed(tmp_path, capsys, rate):
    """``halfcar estimate`` on a braking drive gives every sample the bag's speed, as the node
    does with its speed topic: the rear road is keyed by the distance travelled, the braking
    is taken out of the levelling and carried as the body's pitch. The pitch is then at the
    bench's braking cell (checked 0.037 / 0.012 deg at 10 / 100 Hz); with the speed ignored
    it says it used a constant speed, warns, and is degrees off (the braking taken for the
    mount's pitch)."""
    from estimator_drives import rms_deg

    d, bag = _braking_bag(tmp_path, rate, speed_rate=10.0)
    m = d.t > 2.0  # the bench's scored samples
    common = ["--no-plot", "--measure-noise", "--cg-height", f"{d.effects.cg_height:g}",
              "--sensor-lowpass", "20" if rate <= 10 else "40"]
    out = tmp_path / "est.csv"
    assert main(["estimate", str(bag), "-o", str(out), *common]) == 0
    err = capsys.readouterr().err
    assert "speed: per sample from /speed" in err and "WARNING" not in err
    df = pd.read_csv(out)
    assert rms_deg(df["pitch_rep103_rad"], d.pitch, m) < (0.045 if rate <= 10 else 0.025)
    inside = (np.abs(df["pitch_rep103_rad"] - d.pitch)
              < 1.96 * np.sqrt(df["pitch_var_rad2"]))[m]
    assert inside.mean() >= 0.9

    out2 = tmp_path / "const.csv"
    assert main(["estimate", str(bag), "-o", str(out2), *common, "--constant-speed"]) == 0
    err = capsys.readouterr().err
    assert "speed: constant" in err and "--constant-speed" in err and "WARNING" in err
    assert rms_deg(pd.read_csv(out2)["pitch_rep103_rad"], d.pitch, m) > 1.0


def test_without_a_speed_topic_the_constant_speed_is_said_and_accel_only_still_refused(
        tmp_path, capsys):
    """No speed topic: the constant speed, said with its warning. An accelerometer-only bag
    with a speed topic is still refused in one line (no filter runs without a gyro)."""
    d, bag = _braking_bag(tmp_path, 10.0)
    assert main(["estimate", str(bag), "-o", str(tmp_path / "a.csv"), "--no-plot"]) == 0
    err = capsys.readouterr().err
    assert "speed: constant 1.27 m/s (the default; the bag has no speed topic)" in err
    assert "WARNING" in err
    ts = np.arange(0.0, d.t[-1], 0.1)
    acc_only = series.make_imu_series(d.t, d.accel, None, None, "phone", {"time_offset_ns": 0})
    bag2 = bag_write.write_imu_bag(tmp_path / "acc_only", acc_only, extra={
        "/speed": series.SpeedSeries(ts, np.full(ts.size, 1.0), "base_link",
                                     {"time_offset_ns": 0})})
    out = tmp_path / "b.csv"
    assert main(["estimate", str(bag2), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "no gyro" in err and "Traceback" not in err and not out.exists()
