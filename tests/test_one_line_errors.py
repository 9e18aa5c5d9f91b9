"""One-line errors: no traceback from user input or an environment fault (issue 12, item 4)."""

import errno
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from halfcar.cli import main
from halfcar.io import bag_write
from halfcar.sim.imu import ImuSeries

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "suv_bump_10kmh.yaml"


def _one_line(err: str):
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) == 1, err


@pytest.fixture
def nan_bag(tmp_path):
    n = 100
    imu = ImuSeries(np.arange(n) / 10, np.full((n, 3), np.nan), np.full((n, 3), np.nan))
    return bag_write.write_imu_bag(tmp_path / "nan", imu)


@pytest.mark.parametrize("cmd", [["fit"], ["compare", "--out", "OUT"]])
def test_all_nan_bag_is_one_line(nan_bag, tmp_path, capsys, cmd):
    cmd = [str(tmp_path / "o") if c == "OUT" else c for c in cmd]
    assert main([cmd[0], str(nan_bag), "--scenario", str(SCENARIO), *cmd[1:]]) == 2
    err = capsys.readouterr().err
    _one_line(err)
    assert "NaN" in err and "100" in err


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory):
    d = tmp_path_factory.mktemp("play") / "b"
    assert main(["bag", "record", "--from-sim", "-o", str(d), "--no-truth"]) == 0
    return d


@pytest.mark.parametrize("extra, what", [
    (["--node-name", "bad name"], "--node-name"),
    (["--node-name", "9lives"], "--node-name"),
    (["--remap", "/imu:=/phone imu"], "--remap"),
    (["--remap", "/imu:=/2fast"], "--remap"),
    (["--topics", "/imu//x"], "--topics"),
])
def test_bag_play_bad_names_are_one_line(small_bag, capsys, extra, what):
    assert main(["bag", "play", str(small_bag), *extra]) == 2
    err = capsys.readouterr().err
    _one_line(err)
    assert what in err and "not a valid ROS" in err


def test_bag_record_wait_timeout_is_one_line(tmp_path, capsys):
    pytest.importorskip("rclpy")
    out = tmp_path / "r"
    assert main(["bag", "record", "-o", str(out), "--topics", "/nobody_publishes_this",
                 "--wait-timeout", "0.5"]) == 2
    err = capsys.readouterr().err
    assert "waited 0.5 s for topic /nobody_publishes_this" in err and "Traceback" not in err
    assert not out.exists()


def test_residual_monitor_float_for_an_integer_parameter_is_one_line():
    pytest.importorskip("rclpy")
    p = subprocess.run([sys.executable, "-m", "halfcar_estimator.residual_monitor_node",
                        "--ros-args", "-p", "window:=2.5"], capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 2
    _one_line(p.stderr)
    assert "window" in p.stderr


def test_output_under_a_file_is_one_line_before_any_work(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    t0 = time.perf_counter()
    assert main(["lab", "--sim", "--scenario", str(SCENARIO), "--out", str(f / "sub")]) == 1
    assert time.perf_counter() - t0 < 10  # refused at the start, not after the fit
    err = capsys.readouterr().err
    _one_line(err)
    assert str(f) in err


def test_disk_full_is_one_line_and_leaves_no_partial(tmp_path, capsys, monkeypatch):
    import halfcar.cli.simulate as sim

    def full(r, path):
        Path(path).write_text("t_s,")
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(sim, "write_csv", full)
    csv = tmp_path / "p.csv"
    assert main(["simulate", "--csv", str(csv)]) == 1
    err = capsys.readouterr().err
    _one_line(err)
    assert "no space left on the device" in err
    assert list(tmp_path.iterdir()) == []


def test_permission_denied_is_one_line(tmp_path, capsys, monkeypatch):
    import halfcar.cli.simulate as sim

    def denied(r, path):
        raise PermissionError(errno.EACCES, "Permission denied", str(path))

    monkeypatch.setattr(sim, "write_csv", denied)
    assert main(["simulate", "--csv", str(tmp_path / "p.csv")]) == 1
    err = capsys.readouterr().err
    _one_line(err)
    assert "permission denied" in err


def test_numbers_written_1e6_are_numbers_in_node_parameters():
    from halfcar.common.node_parameters import ConfigError, as_number
    from halfcar_sim import config

    assert config.coerce("kft", "1e6") == 1e6
    assert config.coerce("speed", "2.5E+0") == 2.5
    assert as_number("1_000.5") == 1000.5 and as_number(3) == 3
    with pytest.raises(ConfigError, match="kft must be a number"):
        config.coerce("kft", "stiff")
    with pytest.raises(ConfigError):
        as_number(True)
