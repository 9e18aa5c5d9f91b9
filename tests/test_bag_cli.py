"""``halfcar bag info/convert/record --from-sim`` and the demo's bag, without DDS."""

import json

import numpy as np
import pytest

from halfcar.cli import main
from halfcar.io import bag_read
from halfcar.sim.drive_recipe import DriveRecipe
from halfcar.vehicle.params import GRAVITY


def test_record_from_sim_writes_the_drive_and_its_truth(tmp_path, capsys):
    out = tmp_path / "d"
    assert main(["bag", "record", "--from-sim", "-o", str(out), "--speed", "2.5",
                 "--imu-rate", "50", "--noise", "none", "--mount-rpy", "0,0,0",
                 "--set", "kfs=60000", "--road", '{"type": "bump", "height": 0.03}']) == 0
    assert "ground truth on /truth/*" in capsys.readouterr().out
    imu, truth = bag_read.read_imu(out), bag_read.read_truth(out)
    same, _ = DriveRecipe(vehicle={"kfs": 60000.0}, speed=2.5, rate=50.0, noise="none",
                          road={"type": "bump", "height": 0.03}).simulate()
    np.testing.assert_allclose(imu.accel, same.accel, rtol=1e-12, atol=1e-12)
    assert imu.rate == pytest.approx(50.0)
    # noiseless level phone at the CoG: specific force z = cos(pitch) (heave acc. + g)
    np.testing.assert_allclose(imu.accel[:, 2],
                               np.cos(truth.pitch) * (truth.heave_acceleration + GRAVITY),
                               atol=1e-6)
    assert main(["bag", "record", "--from-sim", "-o", str(out)]) == 2
    assert "exists; not overwriting it (use --force" in capsys.readouterr().err


def test_info_json_and_convert(tmp_path, capsys):
    src = tmp_path / "a"
    assert main(["bag", "record", "--from-sim", "-o", str(src), "--no-truth"]) == 0
    capsys.readouterr()
    assert main(["bag", "info", str(src), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["storage"] == "sqlite3" and [t["name"] for t in info["topics"]] == ["/imu"]
    assert main(["bag", "convert", str(src), str(tmp_path / "m"), "--storage", "mcap"]) == 0
    assert "mcap" in capsys.readouterr().out
    assert bag_read.bag_info(tmp_path / "m").storage == "mcap"
    assert main(["bag", "info", str(tmp_path / "m")]) == 0
    text = capsys.readouterr().out
    assert "Topic: /imu | Type: sensor_msgs/msg/Imu | Count: 61 | Serialization Format: cdr" \
        in text
    assert main(["bag", "info", str(tmp_path / "nothing")]) == 2
    assert "does not exist" in capsys.readouterr().err
