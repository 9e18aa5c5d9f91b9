"""Nothing lost: one rule for every output (halfcar.common.outputs) and every command that writes.

Each test is a row of issue 12's fault matrix: on the old code it lost or mixed data.
"""

import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from halfcar.cli import main
from halfcar.common import outputs
from halfcar.io import bag_format, bag_read, bag_write

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "suv_bump_10kmh.yaml"


@pytest.fixture(scope="module")
def victim(tmp_path_factory):
    """A small bag to protect (recorded from the simulator, no DDS)."""
    d = tmp_path_factory.mktemp("victim") / "victim"
    assert main(["bag", "record", "--from-sim", "-o", str(d), "--no-truth",
                 "--imu-rate", "20"]) == 0
    return d


def _copy(bag, tmp_path, name="bag"):
    dst = tmp_path / name
    shutil.copytree(bag, dst)
    return dst


def _snapshot(path: Path) -> dict:
    return {p.relative_to(path): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


# -- the rule itself --------------------------------------------------------------------------
def test_output_that_is_contains_or_lies_inside_an_input_is_refused_even_with_force(tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    raw = data / "raw.csv"
    raw.write_text("x\n")
    link = tmp_path / "link.csv"
    link.symlink_to(raw)
    for out, why in [(raw, "is one of the inputs"), (link, "is one of the inputs"),
                     (data, "contains"),
                     (tmp_path, "contains"), (raw / "x", "inside")]:
        with pytest.raises(outputs.OutputError, match=why):
            outputs.check_output(out, [raw], force=True)
    with pytest.raises(outputs.OutputError, match="inside"):  # symlinked folder resolved
        (tmp_path / "ldata").symlink_to(data)
        outputs.check_output(tmp_path / "ldata" / "new.yaml", [data], force=True)
    assert raw.read_text() == "x\n"


def test_existing_output_needs_force_and_only_ours_is_replaced(tmp_path):
    f = tmp_path / "f.csv"
    f.write_text("old")
    with pytest.raises(outputs.OutputError, match="use --force"):
        outputs.check_output(f, [], force=False)
    outputs.check_output(f, [], force=True)
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    (theirs / "thesis.tex").write_text("years of work")
    with pytest.raises(outputs.OutputError, match="did not write"):
        outputs.check_output(theirs, [], force=True)
    (theirs / "metadata.yaml").write_text("a bag")  # a rosbag2 folder: ours to replace
    outputs.check_output(theirs, [], force=True)
    empty = tmp_path / "empty"
    empty.mkdir()
    outputs.check_output(empty, [], force=False)  # nothing to lose


def test_staged_output_is_whole_or_absent(tmp_path):
    f = tmp_path / "f.txt"
    f.write_text("old")
    with outputs.claim([f], force=True) as c:
        with pytest.raises(RuntimeError), c.stage(f) as tmp:
            tmp.write_text("half")
            raise RuntimeError("disk died")
    assert f.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.txt"]  # no partial, no lock
    with outputs.claim([f], force=True) as c, c.stage(f) as tmp:
        assert not f.with_name("f.txt").read_text() == "new"
        tmp.write_text("new")
    assert f.read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.txt"]


def test_second_concurrent_run_on_one_output_refuses(tmp_path, capsys):
    csv = tmp_path / "p.csv"
    with outputs.claim([csv]):
        assert main(["simulate", "--csv", str(csv)]) == 2
        assert "being written by another halfcar run" in capsys.readouterr().err
    assert not csv.exists()
    assert main(["simulate", "--csv", str(csv)]) == 0  # the lock went with its holder


# -- the commands -----------------------------------------------------------------------------
def test_convert_onto_its_own_input_keeps_the_input(victim, tmp_path, capsys):
    bag = _copy(victim, tmp_path)
    before = _snapshot(bag)
    for dst in (bag, tmp_path, bag / "inner"):
        assert main(["bag", "convert", str(bag), str(dst), "--storage", "mcap",
                     "--force"]) == 2
        err = capsys.readouterr().err
        assert "even with --force" in err and "corrupt" not in err
    assert _snapshot(bag) == before
    assert len(bag_read.read_imu(bag)) == len(bag_read.read_imu(victim))


def test_convert_of_a_truncated_bag_leaves_no_output(victim, tmp_path, capsys):
    bag = _copy(victim, tmp_path)
    db = next(bag.glob("*.db3"))
    import sqlite3

    con = sqlite3.connect(db)
    con.execute("DELETE FROM messages WHERE id > 5")  # the index still promises them all
    con.commit()
    con.close()
    dst = tmp_path / "out"
    assert main(["bag", "convert", str(bag), str(dst), "--storage", "mcap"]) == 2
    assert "truncated or corrupt" in capsys.readouterr().err
    assert not dst.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bag"]


def test_fit_output_inside_a_bag_is_refused(victim, tmp_path, capsys):
    bag = _copy(victim, tmp_path)
    before = _snapshot(bag)
    assert main(["fit", str(bag), "--scenario", str(SCENARIO), "-o",
                 str(bag / "metadata.yaml"), "--force"]) == 2
    assert "inside the input" in capsys.readouterr().err
    assert _snapshot(bag) == before


def _phyphox(path):
    from phone_samples import phyphox_csv

    t = np.arange(0, 5, 0.01)
    acc = np.tile([0.0, 0.0, 9.80665], (t.size, 1))
    return phyphox_csv(path, t, acc=acc)


def test_import_never_deletes_its_input_and_checks_before_reading(tmp_path, capsys):
    d = tmp_path / "drive"
    d.mkdir()
    raw = d / "raw.csv"
    _phyphox(raw)
    text = raw.read_bytes()
    assert main(["import", "phyphox", str(raw), "-o", str(d), "--force"]) == 2
    assert "contains the input" in capsys.readouterr().err
    assert raw.read_bytes() == text
    # an existing output is refused before any work (the input need not even exist)
    other = tmp_path / "bag"
    other.mkdir()
    (other / "metadata.yaml").write_text("x")
    assert main(["import", "phyphox", str(tmp_path / "missing.csv"), "-o", str(other)]) == 2
    err = capsys.readouterr().err
    assert "exists" in err and "--force" in err and "overwrite=True" not in err


def test_simulate_csv_refuses_an_existing_file_without_force(tmp_path, capsys):
    csv = tmp_path / "p.csv"
    csv.write_text("mine")
    assert main(["simulate", "--csv", str(csv)]) == 2
    assert "use --force" in capsys.readouterr().err
    assert csv.read_text() == "mine"
    assert main(["simulate", "--csv", str(csv), "--force"]) == 0
    assert csv.read_text().startswith("t_s,")


def test_doe_refuses_an_existing_folder_and_bad_options_leave_nothing(tmp_path, capsys):
    out = tmp_path / "d"
    assert main(["doe", "--out", str(out), "--levels", "1"]) == 2
    capsys.readouterr()
    assert not out.exists()
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert main(["doe", "--out", str(out), "--no-plots", "--no-direct"]) == 2
    assert "use --force" in capsys.readouterr().err
    assert (out / "notes.txt").read_text() == "mine"


def test_diagnose_refuses_while_another_run_writes_the_same_json(tmp_path, capsys):
    js = tmp_path / "d.json"
    with outputs.claim([js]):
        assert main(["diagnose", "--sim", "--scenario", str(SCENARIO), "--json", str(js)]) == 2
        assert "being written by another" in capsys.readouterr().err
    assert not js.exists()


def test_compare_out_around_its_bag_is_refused(victim, tmp_path, capsys):
    d = tmp_path / "work"
    d.mkdir()
    bag = _copy(victim, d)
    before = _snapshot(bag)
    assert main(["compare", str(bag), "--scenario", str(SCENARIO), "--out", str(d),
                 "--force"]) == 2
    assert "contains the input" in capsys.readouterr().err
    assert _snapshot(bag) == before


def test_lab_and_demo_refuse_an_existing_folder_without_force(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "report.md").write_text("last week's")
    assert main(["lab", "--sim", "--scenario", str(SCENARIO), "--out", str(out)]) == 2
    assert "use --force" in capsys.readouterr().err
    assert main(["demo", "--out", str(out)]) == 2
    assert "use --force" in capsys.readouterr().err
    assert (out / "report.md").read_text() == "last week's"


# -- recordings that survive their recorder ---------------------------------------------------
RECORDER = r"""
import sys, time
from halfcar.io import bag_format, bag_write
from halfcar.sim.imu import ImuSeries
import numpy as np
path, storage = sys.argv[1], sys.argv[2]
ts = bag_format.typestore()
with bag_write.open_writer(path, storage) as w:
    conn = w.add("/imu", bag_format.IMU_TYPE)
    i = 0
    while True:
        now = time.time_ns()
        imu = ImuSeries(np.array([0.0]), np.array([[float(i), 0.0, 9.81]]), np.zeros((1, 3)))
        (_, msg), = list(bag_write.imu_messages(imu, offset_ns=now))
        w.write(conn, now, ts.serialize_cdr(msg, bag_format.IMU_TYPE))
        i += 1
        if i == 20:
            print("recording", flush=True)
        time.sleep(0.01)
"""


def _record_and_kill(tmp_path, storage, seconds=2.5):
    import signal
    import subprocess
    import sys
    import time

    bag = tmp_path / f"rec_{storage}"
    p = subprocess.Popen([sys.executable, "-c", RECORDER, str(bag), storage],
                         stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "recording"
        time.sleep(seconds)
        killed_at = time.time_ns()
        p.send_signal(signal.SIGKILL)
        p.wait(10)
    finally:
        if p.poll() is None:
            p.kill()
    return bag, killed_at


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_sigkilled_recorder_loses_at_most_the_last_second(tmp_path, capsys, storage):
    bag, killed_at = _record_and_kill(tmp_path, storage)
    assert (bag / "metadata.yaml").is_file()  # written at start and at every commit
    assert main(["bag", "reindex", str(bag)]) == 0
    assert "reindexed" in capsys.readouterr().out
    imu = bag_read.read_imu(bag)
    seq = imu.accel[:, 0]
    np.testing.assert_array_equal(seq, np.arange(len(seq)))  # every message up to the end
    last = int(imu.meta["bag_time_ns"][-1])
    assert (killed_at - last) / 1e9 < 1.0 + 0.3  # commit interval + scheduling slack
    assert len(seq) > 100  # 2.5 s at ~100 Hz: most of the recording is there


def test_force_replaces_a_dead_recordings_folder(tmp_path, capsys):
    bag, _ = _record_and_kill(tmp_path, "sqlite3", seconds=0.2)
    (bag / "metadata.yaml").unlink()  # as if killed before its first commit
    assert main(["bag", "record", "--from-sim", "-o", str(bag), "--no-truth"]) == 2
    assert main(["bag", "record", "--from-sim", "-o", str(bag), "--no-truth", "--force"]) == 0
    assert bag_read.bag_info(bag).message_count > 0


def test_python_api_keeps_its_overwrite_flag(tmp_path):
    from halfcar.sim.imu import ImuSeries

    imu = ImuSeries(np.arange(3) / 10, np.zeros((3, 3)), np.zeros((3, 3)))
    p = bag_write.write_imu_bag(tmp_path / "b", imu)
    with pytest.raises(bag_format.BagError, match="overwrite=True"):
        bag_write.write_imu_bag(p, imu)
    assert bag_write.write_imu_bag(p, imu, overwrite=True) == p
    assert os.path.isdir(p)


def test_reindex_of_a_damaged_mcap_is_one_line_or_a_bag(tmp_path, capsys):
    """`bag reindex` is for damaged bags: a damaged record anywhere gives a readable bag or one
    line naming the file, never a traceback."""
    import numpy as np

    from halfcar.io import bag_read, bag_write
    from halfcar.sim.imu import ImuSeries

    n = 200
    imu = ImuSeries(np.arange(n) / 100.0, np.tile([0.0, 0.0, 9.81], (n, 1)), np.zeros((n, 3)))
    good = bag_write.write_imu_bag(tmp_path / "good", imu, storage="mcap")
    data = (good / "good.mcap").read_bytes()
    outcomes = {0}
    for k, pos in enumerate(range(9, len(data) - 16, max(1, len(data) // 40))):
        bag = tmp_path / f"b{k}"
        bag.mkdir()
        raw = bytearray(data)
        raw[pos:pos + 4] = b"\xff\xff\x00\x01"  # a length or a field gone wrong
        (bag / f"b{k}.mcap").write_bytes(bytes(raw))
        rc = main(["bag", "reindex", str(bag)])
        err = capsys.readouterr().err
        assert rc in (0, 2), (pos, rc)
        if rc == 2:
            assert "Traceback" not in err and err.count("\n") == 1 and str(bag) in err, err
        else:  # reindexed: the bag opens and keeps what was intact before the damage
            kept = sum(t.count for t in bag_read.bag_info(bag).topics)
            assert 0 <= kept <= n
            outcomes.add(kept)
    assert max(outcomes) == n  # damage in the summary section loses no message
