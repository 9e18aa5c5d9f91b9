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
                 "--force", "--no-plot"]) == 0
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
