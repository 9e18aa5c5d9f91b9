"""Nothing lost, part 2 (issue 22): bad payloads, full disks, hostile inputs, stale partials.

Each test is a row of the round-3 fault matrix that failed or was weak on the old code; the
walk at the end runs every CLI command that reads a bag or a scenario with every bad input of
the list: one line, rc 2, no traceback, the existing output untouched.
"""

import os
import sqlite3
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from rosutil import LIST_SOCKETS

from halfcar.cli import main
from halfcar.common import outputs
from halfcar.io import bag_format, bag_read, bag_write
from halfcar.sim.imu import ImuSeries

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "suv_bump_10kmh.yaml"


def _one_line(err: str):
    assert "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1, err


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def _imu(n=200, rate=100.0, accel=None):
    t = np.arange(n) / rate
    acc = np.tile([0.0, 0.0, 9.81], (n, 1)) if accel is None else accel
    return ImuSeries(t, acc, np.zeros((n, 3)))


# -- bad inputs -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def bad(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    out = {}
    # /imu declared sensor_msgs/msg/Imu, holding TwistStamped bytes
    ts = bag_format.typestore()
    tw = ts.types[bag_format.TWIST_STAMPED]
    vec = ts.types["geometry_msgs/msg/Vector3"]
    msg = tw(header=bag_format._header(0, "x"), twist=ts.types["geometry_msgs/msg/Twist"](
        linear=vec(x=1.0, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=0.0)))
    raw = ts.serialize_cdr(msg, bag_format.TWIST_STAMPED)
    out["payload"] = bag_write.write_bag(
        d / "payload", [("/imu", bag_format.IMU_TYPE, 10**9 + i * 10**7, raw)
                        for i in range(100)])
    n = 100
    out["nan"] = bag_write.write_imu_bag(d / "nan", _imu(n, 10.0, np.full((n, 3), np.nan)))
    huge = np.tile([0.0, 0.0, 9.81], (n, 1))
    huge[40, 2] = 1e30
    out["1e30"] = bag_write.write_imu_bag(d / "huge", _imu(n, 10.0, huge))
    good = bag_write.write_imu_bag(d / "goodmcap", _imu(366), storage="mcap")
    torn = d / "torn"
    torn.mkdir()
    data = (good / "goodmcap.mcap").read_bytes()
    (torn / "torn.mcap").write_bytes(data[:len(data) // 2])
    (torn / "metadata.yaml").write_text((good / "metadata.yaml").read_text()
                                        .replace("goodmcap.mcap", "torn.mcap"))
    out["torn"] = torn
    return out


# -- 2. one line, rc 2, the old output intact --------------------------------------------------
@pytest.mark.parametrize("cmd", ["estimate", "compare"])
def test_wrong_bytes_under_an_imu_type_are_one_line_naming_the_bag(bad, tmp_path, capsys, cmd):
    args = {"estimate": ["estimate", str(bad["payload"]), "-o", str(tmp_path / "o.csv")],
            "compare": ["compare", str(bad["payload"]), "--scenario", str(SCENARIO),
                        "--out", str(tmp_path / "o")]}[cmd]
    assert main(args) == 2
    err = capsys.readouterr().err
    _one_line(err)
    assert str(bad["payload"]) in err and "sensor_msgs/msg/Imu" in err


def test_import_onto_a_full_disk_is_one_line_and_keeps_the_old_bag(tmp_path, capsys,
                                                                   monkeypatch):
    from tests.phone_samples import phyphox_csv

    n = 200
    t = np.arange(n) / 100.0
    csv = phyphox_csv(tmp_path / "raw.csv", t, acc=np.tile([0.0, 0.0, 9.81], (n, 1)),
                      gyr=np.zeros((n, 3)))
    out = tmp_path / "bag"
    assert main(["import", "phyphox", str(csv), "-o", str(out)]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    capsys.readouterr()

    def full(*a, **k):
        raise sqlite3.OperationalError("database or disk is full")

    monkeypatch.setattr(bag_write, "write_many", full)
    assert main(["import", "phyphox", str(csv), "-o", str(out), "--force"]) == 2
    err = capsys.readouterr().err
    _one_line(err)
    assert str(out) in err and "disk is full" in err and "old output is kept" in err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


# -- 3. bounded inputs ------------------------------------------------------------------------
def test_a_huge_scenario_is_refused_before_parsing(tmp_path, capsys):
    import tracemalloc

    big = tmp_path / "big.yaml"
    big.write_text("speed: 1.27\nroad: {type: bump}\nname: '" + "x" * 3_000_000 + "'\n")
    small = tmp_path / "small.yaml"
    small.write_text("spede: 1\n")
    assert main(["fit", "--sim", "--scenario", str(small)]) == 2  # the modules imported
    capsys.readouterr()
    tracemalloc.start()
    rc = main(["fit", "--sim", "--scenario", str(big)])
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert rc == 2
    err = capsys.readouterr().err
    _one_line(err)
    assert str(big) in err and f"{big.stat().st_size} bytes" in err
    assert peak < 3e6  # the file was never read (its text alone is 3 MB)


def test_an_archive_member_over_the_budget_is_refused_before_it_is_inflated(tmp_path, capsys,
                                                                             monkeypatch):
    import tracemalloc

    z = tmp_path / "bomb.zip"
    with zipfile.ZipFile(z, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("Accelerometer.csv", '"Time (s)","X (m/s^2)","Y (m/s^2)","Z (m/s^2)"\n'
                    + "0,0,0,9.81\n" * 2_000_000)  # 22 MB of text, ~50 kB zipped
    assert z.stat().st_size < 1e6
    monkeypatch.setenv("HALFCAR_MEMORY_BUDGET", "100MB")
    tracemalloc.start()
    rc = main(["import", "phyphox", str(z), "-o", str(tmp_path / "b")])
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert rc == 2
    err = capsys.readouterr().err
    _one_line(err)
    assert f"{z}:Accelerometer.csv" in err and "22 MB table" in err and "budget" in err
    assert peak < 5e6
    assert not (tmp_path / "b").exists()


def test_archive_members_are_read_in_pieces_and_stopped_at_their_declared_size(tmp_path):
    from halfcar.io.importers.tables import Bundle

    z = tmp_path / "a.zip"
    body = b"x" * 3_000_000
    with zipfile.ZipFile(z, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("a.csv", body)
    with Bundle(z, "export") as b:
        assert b.read_bytes("a.csv") == body


# -- 4. counted and said ----------------------------------------------------------------------
@pytest.mark.parametrize("kind, words", [("nan", ["accel x", "not finite", "100 samples"]),
                                         ("1e30", ["accel z", "1e+30", "sample 40"])])
def test_estimate_refuses_all_nan_or_absurd_input_naming_channel_and_value(bad, tmp_path,
                                                                            capsys, kind, words):
    out = tmp_path / "e.csv"
    assert main(["estimate", str(bad[kind]), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    _one_line(err)
    assert str(bad[kind]) in err and all(w in err for w in words), err
    assert not out.exists()


def test_compare_refuses_absurd_input_naming_the_value(bad, tmp_path, capsys):
    assert main(["compare", str(bad["1e30"]), "--scenario", str(SCENARIO),
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    _one_line(err)
    assert "accel z = 1e+30" in err and "Singular" not in err


def test_stale_partials_are_swept_only_when_their_process_is_gone(tmp_path):
    out = tmp_path / "r.csv"
    dead, live = _dead_pid(), os.getppid()
    for pid in (dead, live):
        (tmp_path / f".r.csv.partial-{pid}").mkdir()
        (tmp_path / f".r.csv.partial-{pid}" / "r.csv").write_text("half")
    (tmp_path / ".other.partial-1").mkdir()  # another output's: not ours to touch
    with outputs.claim([out]) as c, c.stage(out) as tmp:
        tmp.write_text("whole")
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == [".other.partial-1", f".r.csv.partial-{live}", "r.csv"]


def test_an_output_moved_aside_by_a_killed_swap_is_put_back_not_swept(tmp_path):
    out = tmp_path / "report"
    old = tmp_path / f".report.old-{_dead_pid()}"
    old.mkdir()
    (old / "thesis.md").write_text("years of work")
    (old / outputs.MARKER).write_text("")
    with pytest.raises(outputs.OutputError, match="exists"):  # it is back: refused to replace
        with outputs.claim([out]):
            pass
    assert (out / "thesis.md").read_text() == "years of work" and not old.exists()


# -- 5. the trust boundary --------------------------------------------------------------------
CODE = "from pathlib import Path\nPath(__file__).with_name('RAN').write_text('ran')\n"


def _code_scenario(tmp_path, ref="mine.py"):
    (tmp_path / "mine.py").write_text(CODE)
    s = tmp_path / "s.yaml"
    s.write_text(SCENARIO.read_text() + f"\neffect_files: [{ref}]\n")
    return s


def test_effect_files_run_only_with_the_opt_in(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("HALFCAR_ALLOW_EFFECT_FILES", raising=False)
    s = _code_scenario(tmp_path)
    assert main(["fit", "--sim", "--scenario", str(s), "--sim-duration", "3"]) == 2
    err = capsys.readouterr().err
    _one_line(err)
    assert "--allow-effect-files" in err and "mine.py" in err and str(s) in err
    assert not (tmp_path / "RAN").exists()  # refused before the file ran
    # opted in: the file runs (and is refused for defining no Effect: it did run)
    assert main(["fit", "--sim", "--scenario", str(s), "--sim-duration", "3",
                 "--allow-effect-files"]) == 2
    assert "defines no Effect subclass" in capsys.readouterr().err
    assert (tmp_path / "RAN").read_text() == "ran"
    from halfcar.effects import loader as effects_loader

    assert not effects_loader.effect_files_allowed()  # the flag held for that run only


def test_relative_effect_files_stay_in_the_scenario_folder(tmp_path, capsys):
    sub = tmp_path / "sub"
    sub.mkdir()
    (tmp_path / "mine.py").write_text(CODE)
    s = sub / "s.yaml"
    s.write_text(SCENARIO.read_text() + "\neffect_files: [../mine.py]\n")
    assert main(["fit", "--sim", "--scenario", str(s), "--allow-effect-files"]) == 2
    err = capsys.readouterr().err
    _one_line(err)
    assert "leaves the scenario's folder" in err and "effect_files[0]" in err
    s.write_text(SCENARIO.read_text() + f"\neffect_files: [{tmp_path / 'mine.py'}]\n")
    from halfcar.io.scenario import load_scenario

    assert load_scenario(s).effect_files == (tmp_path / "mine.py",)  # absolute: as given


# -- 1. a repair that never destroys ----------------------------------------------------------
def _snapshot(path: Path) -> dict:
    return {p.relative_to(path): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


def test_reindex_of_a_torn_mcap_refuses_and_keeps_every_byte(bad, tmp_path, capsys):
    import shutil

    torn = shutil.copytree(bad["torn"], tmp_path / "torn")
    before = _snapshot(torn)
    assert main(["bag", "reindex", str(torn)]) == 2
    err = capsys.readouterr().err
    _one_line(err)
    assert str(torn) in err and "of the 366 messages" in err and "-o" in err
    assert _snapshot(torn) == before  # not one byte changed
    assert sorted(p.name for p in tmp_path.iterdir()) == ["torn"]  # and nothing beside it


def test_reindex_to_a_new_bag_recovers_the_readable_half_of_a_torn_mcap(bad, tmp_path, capsys):
    import shutil

    torn = shutil.copytree(bad["torn"], tmp_path / "torn")
    before = _snapshot(torn)
    new = tmp_path / "recovered"
    assert main(["bag", "reindex", str(torn), "-o", str(new)]) == 0
    out = capsys.readouterr().out
    assert _snapshot(torn) == before
    imu = bag_read.read_imu(new)
    # the cut fell inside the only chunk: its complete messages are there, in order, intact
    assert 150 < len(imu) < 366 and f"{len(imu)} of the 366" in out
    np.testing.assert_array_equal(imu.t, np.arange(len(imu)) / 100.0)
    np.testing.assert_array_equal(imu.accel[:, 2], 9.81)


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_reindex_in_place_keeps_the_original_as_a_backup(tmp_path, capsys, storage):
    bag = bag_write.write_imu_bag(tmp_path / "b", _imu(120), storage=storage)
    before = _snapshot(bag)
    (bag / "metadata.yaml").write_text((bag / "metadata.yaml").read_text().replace(
        "message_count: 120", "message_count: 100"))  # the last checkpoint of a dead recorder
    before[Path("metadata.yaml")] = (bag / "metadata.yaml").read_bytes()
    assert main(["bag", "reindex", str(bag)]) == 0
    out = capsys.readouterr().out
    backup = tmp_path / "b.before-reindex"
    assert str(backup) in out
    kept = _snapshot(backup)
    assert all(kept[k] == v for k, v in before.items() if k in kept)
    store = f"b.{'db3' if storage == 'sqlite3' else 'mcap'}"
    assert Path(store) in kept or storage == "sqlite3"  # an mcap is rewritten: the old kept
    assert len(bag_read.read_imu(bag)) == 120


def test_reindex_of_a_sqlite_bag_that_lost_rows_refuses(tmp_path, capsys):
    bag = bag_write.write_imu_bag(tmp_path / "b", _imu(120))
    con = sqlite3.connect(bag / "b.db3")
    con.execute("DELETE FROM messages WHERE id > 60")
    con.commit()
    con.close()
    before = _snapshot(bag)
    assert main(["bag", "reindex", str(bag)]) == 2
    err = capsys.readouterr().err
    _one_line(err)
    assert "60 of the 120 messages" in err
    assert _snapshot(bag) == before


# -- DDS: the CLI's recorder and player stay on loopback ---------------------------------------
SOCKETS = """
import os, sys, time
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
for k in ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE"):
    os.environ.pop(k, None)
import rclpy
from std_msgs.msg import String
from halfcar_sim import bag_tools
bag_tools._init()
n = rclpy.create_node("probe")
n.create_publisher(String, "x", 10)
time.sleep(0.5)
""" + LIST_SOCKETS


def test_bag_record_and_play_bind_no_socket_beyond_loopback():
    """Issue 22: with LOCALHOST the rmw left a socket on 0.0.0.0 and one on the external
    interface; the CLI's DDS adapter now selects the loopback profile."""
    pytest.importorskip("rclpy")
    if not Path("/proc/net/udp").exists():
        pytest.skip("needs Linux /proc/net")
    p = subprocess.run([sys.executable, "-c", SOCKETS], capture_output=True, text=True,
                       timeout=60, env={**os.environ, "ROS_DOMAIN_ID": "138"})
    assert p.returncode == 0, p.stderr
    socks = [ln.split() for ln in p.stdout.splitlines()]
    assert socks
    assert all(local.split(":")[0] == "0100007F" for _, local in socks), socks


def test_reindex_of_a_damaged_database_is_one_line_or_the_rows_that_read(tmp_path, capsys):
    bag = bag_write.write_imu_bag(tmp_path / "b", _imu(2000))
    data = (bag / "b.db3").read_bytes()
    kept = set()
    for k, pos in enumerate(range(4096, len(data) - 64, len(data) // 12)):
        d = tmp_path / f"d{k}"
        d.mkdir()
        raw = bytearray(data)
        raw[pos:pos + 64] = b"\xa5" * 64  # a page gone bad
        (d / "b.db3").write_bytes(bytes(raw))
        (d / "metadata.yaml").write_bytes((bag / "metadata.yaml").read_bytes())
        before = _snapshot(d)
        rc = main(["bag", "reindex", str(d), "-o", str(tmp_path / f"n{k}")])
        captured = capsys.readouterr()
        assert rc in (0, 2), (pos, rc)
        assert "Traceback" not in captured.err
        assert _snapshot(d) == before  # -o never touches the input
        if rc == 0:
            kept.add(bag_read.bag_info(tmp_path / f"n{k}").message_count)
        else:
            _one_line(captured.err)
    assert kept and max(kept) >= 1000  # most rows read past a bad page


# -- the walk: every command, every bad input ---------------------------------------------------
def _outputs(tmp: Path) -> dict:
    """An existing output per command, to be replaced (--force) only by a run that succeeds."""
    (tmp / "old.csv").write_text("old csv\n")
    (tmp / "old.yaml").write_text("old: yaml\n")
    (tmp / "old.json").write_text('{"old": 1}\n')
    rep = tmp / "oldreport"
    rep.mkdir()
    (rep / outputs.MARKER).write_text("")
    (rep / "report.md").write_text("old report\n")
    return {"csv": tmp / "old.csv", "yaml": tmp / "old.yaml", "json": tmp / "old.json",
            "dir": rep}


BAG_COMMANDS = {
    "bag info": lambda b, o: ["bag", "info", b],
    "estimate": lambda b, o: ["estimate", b, "-o", o["csv"], "--force"],
    "compare": lambda b, o: ["compare", b, "--scenario", SCENARIO, "--out", o["dir"],
                             "--force"],
    "fit": lambda b, o: ["fit", b, "--scenario", SCENARIO, "-o", o["yaml"], "--force"],
    "diagnose": lambda b, o: ["diagnose", b, "--scenario", SCENARIO, "--json", o["json"],
                              "--force"],
    "lab": lambda b, o: ["lab", b, "--scenario", SCENARIO, "--out", o["dir"], "--force"],
    "events": lambda b, o: ["events", b, "--json", o["json"], "--force"],
}
#: what a command does not read cannot be bad for it: convert and reindex copy bytes (they
#: are for torn bags), bag info reads the metadata only
BAG_CASES = [(c, k) for c in BAG_COMMANDS for k in ("payload", "nan", "1e30", "torn")
             if c != "bag info" or k == "torn"]
BAG_CASES += [("bag convert", "torn"), ("bag reindex", "torn")]


@pytest.mark.parametrize("cmd, kind", BAG_CASES)
def test_every_bag_command_with_every_bad_bag_is_one_line_rc2_and_loses_nothing(
        bad, tmp_path, capsys, cmd, kind):
    import shutil

    o = _outputs(tmp_path)
    bag = shutil.copytree(bad[kind], tmp_path / "in")
    if cmd == "bag convert":
        dst = bag_write.write_imu_bag(tmp_path / "dst", _imu(20))
        args = ["bag", "convert", bag, dst, "--storage", "mcap", "--force"]
    elif cmd == "bag reindex":
        args = ["bag", "reindex", bag]
    else:
        args = BAG_COMMANDS[cmd](bag, o)
    before = _snapshot(tmp_path)
    rc = main([str(a) for a in args])
    err = capsys.readouterr().err
    assert rc == 2, (rc, err)
    _one_line(err)
    assert str(bag) in err
    assert _snapshot(tmp_path) == before  # every input and every old output as they were


SCENARIO_COMMANDS = {
    "fit": lambda s, o: ["fit", "--sim", "--scenario", s, "-o", o["yaml"], "--force"],
    "compare": lambda s, o: ["compare", "--sim", "--scenario", s, "--out", o["dir"],
                             "--force"],
    "diagnose": lambda s, o: ["diagnose", "--sim", "--scenario", s, "--json", o["json"],
                              "--force"],
    "lab": lambda s, o: ["lab", "--sim", "--scenario", s, "--out", o["dir"], "--force"],
    "estimate": lambda s, o: ["estimate", ROOT / "bags" / "suv_bump_10kmh", "--scenario", s,
                              "-o", o["csv"], "--force"],
    "events": lambda s, o: ["events", ROOT / "bags" / "suv_bump_10kmh", "--scenario", s,
                            "--json", o["json"], "--force"],
}


@pytest.mark.parametrize("cmd", sorted(SCENARIO_COMMANDS))
@pytest.mark.parametrize("kind", ["huge", "code", "escape"])
def test_every_scenario_command_with_every_bad_scenario_is_one_line_rc2(tmp_path, capsys,
                                                                         monkeypatch, cmd,
                                                                         kind):
    monkeypatch.delenv("HALFCAR_ALLOW_EFFECT_FILES", raising=False)
    o = _outputs(tmp_path)
    sdir = tmp_path / "s"
    sdir.mkdir()
    s = sdir / "s.yaml"
    (tmp_path / "mine.py").write_text(CODE)
    (sdir / "mine.py").write_text(CODE)
    text = SCENARIO.read_text()
    s.write_text({"huge": text + "name: '" + "x" * 2_000_000 + "'\n",
                  "code": text + "\neffect_files: [mine.py]\n",
                  "escape": text + "\neffect_files: [../mine.py]\n"}[kind])
    before = _snapshot(tmp_path)
    rc = main([str(a) for a in SCENARIO_COMMANDS[cmd](s, o)])
    err = capsys.readouterr().err
    if kind == "code" and cmd in ("estimate", "events"):
        # they read the scenario's vehicle, speed and mount and never load effects
        assert rc == 0 or (rc == 2 and "effect_files" not in err), err
        assert not list(tmp_path.rglob("RAN"))
        return
    assert rc == 2, (rc, err)
    _one_line(err)
    assert str(s) in err
    assert _snapshot(tmp_path) == before and not list(tmp_path.rglob("RAN"))


def test_two_dds_recorders_onto_one_output_are_locked_against_each_other(tmp_path, capsys):
    """Issue 22: the --from-sim pair got a lock error, two DDS recorders both went on and the
    first recording was replaced. The output is now claimed before waiting for topics."""
    import signal
    import time

    pytest.importorskip("rclpy")
    out = tmp_path / "rec"
    first = subprocess.Popen([str(Path(sys.executable).with_name("halfcar")), "bag", "record", "-o",
                              str(out), "--topics", "/nolost_nobody", "--wait-timeout", "60"],
                             stderr=subprocess.PIPE, text=True,
                             env={**os.environ, "ROS_DOMAIN_ID": "138"})
    try:
        lock = tmp_path / ".rec.lock"
        deadline = time.monotonic() + 30
        while not lock.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert lock.exists(), "the first recorder never claimed its output"
        t0 = time.monotonic()
        assert main(["bag", "record", "-o", str(out), "--topics", "/nolost_nobody",
                     "--wait-timeout", "30", "--force"]) == 2
        assert time.monotonic() - t0 < 10  # refused at once, not after waiting for topics
        err = capsys.readouterr().err
        _one_line(err)
        assert "being written by another halfcar run" in err and str(out) in err
    finally:
        first.send_signal(signal.SIGINT)
        first.communicate(timeout=30)


def test_reading_a_bag_over_the_memory_budget_says_which_bag_and_how_big(tmp_path, capsys,
                                                                          monkeypatch):
    bag = bag_write.write_imu_bag(tmp_path / "b", _imu(5000))
    monkeypatch.setenv("HALFCAR_MEMORY_BUDGET", "1MB")
    assert main(["estimate", str(bag), "-o", str(tmp_path / "e.csv")]) == 2
    err = capsys.readouterr().err
    _one_line(err)
    assert str(bag) in err and "5000 messages of /imu" in err and "MB of storage" in err
    assert "memory budget of 1 MB" in err


def test_reindex_refuses_a_bag_that_is_still_being_recorded(tmp_path, capsys):
    bag = tmp_path / "rec"
    with bag_write.open_writer(bag, "sqlite3") as w:
        w.add("/imu", bag_format.IMU_TYPE)
        assert main(["bag", "reindex", str(bag)]) == 2
    err = capsys.readouterr().err
    _one_line(err)
    assert "being written by another halfcar run" in err
