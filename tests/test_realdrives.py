"""Real drives: accelerometer-only recordings, 400 Hz stamps with holes and jitter, one clock
per bag, a window and the phone's tilt at import, trust stated with every result, a fitted
vehicle reused on its own drive, and the MCAP view (read back with the ``mcap`` reader).

Every bag here is built in the test from the bundled 10 Hz drive or a simulated 400 Hz one.
"""

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from phone_samples import G, gps_track, phyphox_export, sensorlog_csv

from halfcar.cli import main
from halfcar.io.bag_read import read_imu
from halfcar.io.bag_write import write_imu_bag
from halfcar.io.series import SpeedSeries, make_imu_series

ROOT = Path(__file__).resolve().parents[1]
BAG = ROOT / "bags" / "suv_bump_10kmh"
SCENARIO = ROOT / "bags" / "suv_bump_10kmh.scenario.yaml"


def _accel_only(src, dst, mode, extra=None):
    """The bag ``src`` with its gyro absent (REP-145 covariance[0] = -1), zero-filled or NaN."""
    imu = read_imu(src)
    gyro = {"absent": None, "zero": np.zeros_like(imu.gyro),
            "nan": np.full_like(imu.gyro, np.nan)}[mode]
    out = make_imu_series(imu.t, imu.accel, gyro, None, imu.frame_id,
                          {"time_offset_ns": imu.meta["time_offset_ns"]})
    write_imu_bag(dst, out, extra=extra or {})
    return dst


@pytest.fixture(scope="module")
def gyro_bags(tmp_path_factory):
    d = tmp_path_factory.mktemp("accel_only")
    return {m: _accel_only(BAG, d / m, m) for m in ("absent", "zero", "nan")}


# -- 1. accelerometer only, through every command ------------------------------------------
# (a zero-filled gyro: the 400 Hz events test and the estimator's refusal below)
@pytest.mark.parametrize("mode", ["absent", "nan"])
def test_compare_and_events_run_on_a_bag_without_a_gyro(gyro_bags, mode, tmp_path, capsys):
    bag = gyro_bags[mode]
    assert main(["events", str(bag), "--scenario", str(SCENARIO)]) == 0
    out = capsys.readouterr().out
    assert "no gyro: events from the accelerometer alone" in out
    # the bundled drive's one bump is found at the same time as with the gyro
    rows = [ln.split() for ln in out.splitlines() if ln.strip().startswith("0 ")]
    assert len(rows) == 1 and 1.0 < float(rows[0][1]) < 2.2
    assert main(["compare", str(bag), "--scenario", str(SCENARIO), "--out",
                 str(tmp_path / "c")]) == 0
    out = capsys.readouterr().out
    assert "absent: gyro_y" in out
    rep = json.loads((tmp_path / "c" / "compare.json").read_text())
    assert set(rep["channels"]) == {"accel_x", "accel_z"}
    assert rep["channels"]["accel_z"]["fit_percent"] > 90  # the true model of the bag


def test_fit_and_estimate_on_a_bag_without_a_gyro(gyro_bags, tmp_path, capsys):
    bag = gyro_bags["absent"]
    assert main(["fit", str(bag), "--scenario", str(SCENARIO), "--params", "kfs,bf",
                 "--json", str(tmp_path / "f.json")]) == 0
    d = json.loads((tmp_path / "f.json").read_text())
    kfs = next(p for p in d["parameters"] if p["name"] == "kfs")
    assert abs(kfs["value"] - 1e5) < 4 * kfs["std_error"]  # the bag's true spring
    # zero-filled is no gyro either: the estimator refuses in one line that is true
    capsys.readouterr()
    rc = main(["estimate", str(gyro_bags["zero"]), "-o", str(tmp_path / "e.csv")])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1
    assert "no accelerometer-only estimator" in err and "compare, fit, diagnose" in err
    assert not (tmp_path / "e.csv").exists()


def test_diagnose_and_lab_run_on_a_bag_without_a_gyro(gyro_bags, tmp_path, capsys):
    bag = gyro_bags["absent"]
    assert main(["diagnose", str(bag), "--scenario", str(SCENARIO), "--candidates",
                 "braking_pitch", "--json", str(tmp_path / "d.json"),
                 "--mcap", str(tmp_path / "d.mcap")]) == 0
    d = json.loads((tmp_path / "d.json").read_text())
    assert set(d["base"]["fit_percent"]) == {"accel_x", "accel_z"}
    assert "no /estimate: the recording has no gyro" in capsys.readouterr().out
    msgs, _ = _read_mcap(tmp_path / "d.mcap")
    assert {"/measured", "/model", "/residual", "/imu"} <= set(msgs)
    assert "/estimate" not in msgs and set(msgs["/measured"][0]) == {"timestamp", "accel_x",
                                                                     "accel_z"}
    assert main(["lab", str(bag), "--scenario", str(SCENARIO), "--candidates",
                 "braking_pitch", "--max-steps", "1", "--out", str(tmp_path / "lab"),
                 "--mcap", str(tmp_path / "l.mcap")]) == 0
    assert (tmp_path / "lab" / "vehicle.yaml").exists()
    assert "final model: " in capsys.readouterr().out
    msgs, _ = _read_mcap(tmp_path / "l.mcap")
    assert {"/measured", "/model", "/residual"} <= set(msgs)


# -- 400 Hz stamps with holes and jitter ----------------------------------------------------
def _imu_400hz(seed=3, duration=12.0):
    from halfcar.calibration.alignment import simulate_drive
    from halfcar.io.scenario import load_scenario
    from halfcar.sim.imu import ImuNoise

    sc = load_scenario(SCENARIO)
    imu = simulate_drive(sc.vehicle, sc.road, sc.speed, mount=sc.imu.mount, rate=400.0,
                         noise=ImuNoise(accel_std=0.03), t_bump=5.0, duration=duration,
                         seed=seed)
    rng = np.random.default_rng(seed)
    t = imu.t + rng.normal(0, 0.15e-3, imu.t.size)  # 0.15 ms stamp jitter
    # four 8-9 ms holes close together (2-, 1- and 2-sample pieces between them), as the
    # phyphox drive has them: the phone's clock stalls, the samples go on
    for k, hole in ((1000, 8.2e-3), (1002, 8.9e-3), (1003, 8.5e-3), (1005, 8.7e-3)):
        t[k:] += hole - 2.5e-3
    return make_imu_series(t, imu.accel, np.zeros((t.size, 3)), None, "base_link", {})


def test_decimate_bridges_short_holes_and_drops_pieces_too_short_to_analyse():
    from halfcar.io.resample import MIN_SEGMENT_S, decimate_imu

    imu = _imu_400hz()
    res = decimate_imu(imu)
    rec = res.record
    assert len(res.segments) == 1 and not rec.gaps
    assert len(rec.bridged) == 4
    assert all(7e-3 < g.length < 1.0 / rec.target_rate for g in rec.bridged)
    assert "bridged" in rec.describe()
    assert rec.output_rate == pytest.approx(100.0, rel=0.002)  # 400 Hz / 4, holes not a rate
    # a real gap (0.4 s) is never bridged; a 0.5 s piece between two gaps is dropped, said
    t = imu.t.copy()
    t[2000:] += 0.4
    t[2200:] += 0.4
    res = decimate_imu(make_imu_series(t, imu.accel, None, None, "base_link", {}))
    assert len(res.record.gaps) == 2 and len(res.segments) == 2
    (a, b, n), = res.record.dropped
    assert b - a < MIN_SEGMENT_S and n == 200
    assert "dropped" in res.record.describe()


def test_events_on_400hz_with_holes_jitter_and_a_zero_gyro_do_not_crash():
    from halfcar.analysis.events import scan_events
    from halfcar.io.scenario import load_scenario

    sc = load_scenario(SCENARIO)
    scan = scan_events(_imu_400hz(), vehicle=sc.vehicle, scenario_speed=sc.speed)
    assert not scan.has_gyro
    assert any(abs(e.time - 5.0) < 0.5 for e in scan.events)  # the bump, at 5 s


# -- 2. one time base per bag ----------------------------------------------------------------
def _device_signals(n=600, rate=100.0):
    t = np.arange(n) / rate
    acc = np.tile([0.0, 0.0, G], (n, 1)) + 0.05 * np.sin(2 * np.pi * 1.3 * t)[:, None]
    gyr = np.column_stack([0.01 * np.sin(2 * np.pi * 0.7 * t), np.zeros(n), np.zeros(n)])
    return t, acc, gyr


def test_sensorlog_local_time_without_zone_is_put_on_the_gps_clock(tmp_path):
    from halfcar.io.importers import sensorlog

    t, acc, gyr = _device_signals()
    gps = gps_track(6.0)
    p = sensorlog_csv(tmp_path / "log.csv", t, acc, gyr, location=gps,
                      tz="America/New_York", zone=False)
    imu = sensorlog.load(p)
    spd = imu.meta["speed"]
    # the speed lies on the IMU's clock (it was 18 000 s after it: local time read as UTC)
    assert spd.t.min() >= imu.t.min() - 1.0 and spd.t.max() <= imu.t.max() + 1.0
    abs_t = imu.meta["time_offset_ns"] / 1e9 + imu.t
    assert abs(abs_t[0] - 1765627200.25) < 0.01  # true UTC
    lines = imu.meta["import_report"].lines
    assert any("UTC-05:00" in n for n in lines)
    assert "clock: UNIX epoch (UTC), first sample 2025-12-13 12:00:00 UTC" in lines


def test_import_refuses_streams_on_different_clocks(tmp_path):
    from halfcar.io.importers import FormatError, ImportReport, finish

    t, acc, gyr = _device_signals()
    far = SpeedSeries(t + 18000.0, np.full(t.size, 10.0))
    with pytest.raises(FormatError, match="do not overlap the IMU's.*different clocks"):
        finish("x", t, acc, gyr, ImportReport("x"), speed=far)


def test_every_command_warns_of_a_topic_that_does_not_overlap_the_imu(tmp_path, capsys):
    imu = read_imu(BAG)
    far = SpeedSeries(imu.t + 18000.0, np.full(len(imu), 2.78))
    bag = tmp_path / "b"
    write_imu_bag(bag, imu, extra={"/odom_far": far})
    assert main(["events", str(bag), "--scenario", str(SCENARIO), "--no-speed-topic"]) == 0
    out = capsys.readouterr().out
    assert "/odom_far spans" in out and "do not overlap" in out and "+18000 s apart" in out
    from halfcar.cli._drives import topic_overlap_warnings

    assert topic_overlap_warnings(BAG, imu) == []  # the bundled bag's truth shares its clock


def test_import_window_is_relative_to_the_first_imu_sample(tmp_path, capsys):
    t, acc, gyr = _device_signals(n=1000)
    gps = gps_track(10.0)
    src = sensorlog_csv(tmp_path / "log.csv", t, acc, gyr, location=gps)
    assert main(["import", "sensorlog", str(src), "-o", str(tmp_path / "w"), "--start", "2",
                 "--end", "5"]) == 0
    imu = read_imu(tmp_path / "w")
    full = read_imu(_import(tmp_path, src))
    t0 = full.t[0] + full.meta["time_offset_ns"] / 1e9
    rel = imu.t + imu.meta["time_offset_ns"] / 1e9 - t0
    assert rel.min() >= 2.0 - 1e-9 and rel.max() <= 5.0 + 1e-9 and rel.max() - rel.min() > 2.9
    from halfcar.io.bag_read import read_speed

    sp = read_speed(tmp_path / "w")
    assert sp.t.min() >= imu.t.min() - 1e-9 and sp.t.max() <= imu.t.max() + 1e-9
    capsys.readouterr()
    with pytest.raises(SystemExit):
        main(["import", "--help"])
    assert "relative to the first IMU sample" in " ".join(capsys.readouterr().out.split())


def _import(tmp_path, src):
    out = tmp_path / "full"
    if not out.exists():
        assert main(["import", "sensorlog", str(src), "-o", str(out)]) == 0
    return out


# -- 3. the phone's tilt from gravity at import ------------------------------------------------
def test_a_tilted_phone_is_warned_about_and_levelled_on_request(tmp_path, capsys):
    from scipy.spatial.transform import Rotation

    n = 800
    t = np.arange(n) / 400.0
    rng = np.random.default_rng(0)
    # phyphox "Acceleration with g", no gyro, the phone leaning back 46 deg: z reads +6.8
    tilt = Rotation.from_euler("x", 46.0, degrees=True)
    acc = tilt.inv().apply(np.tile([0.0, 0.0, G], (n, 1))) + rng.normal(0, 0.02, (n, 3))
    src = phyphox_export(tmp_path / "p.zip", t, acc)
    assert main(["import", "phyphox", str(src), "-o", str(tmp_path / "a"), "--mount",
                 "vehicle"]) == 0
    out = capsys.readouterr().out
    assert "WARNING: gravity is 46 deg from +z" in out and "--level" in out
    assert np.median(read_imu(tmp_path / "a").accel[:, 2]) == pytest.approx(6.8, abs=0.1)
    assert main(["import", "phyphox", str(src), "-o", str(tmp_path / "b"), "--mount",
                 "vehicle", "--level"]) == 0
    out = capsys.readouterr().out
    assert "--level: rotated by roll" in out and "WARNING: gravity" not in out
    lev = read_imu(tmp_path / "b")
    assert lev.gyro is None
    np.testing.assert_allclose(np.median(lev.accel, axis=0), [0, 0, G], atol=0.02)


# -- 4. trust stated with every result -------------------------------------------------------
def test_peak_errors_of_negative_peaks_say_smaller_when_the_model_peak_is_smaller():
    from halfcar.analysis.compare import peak_error_percent, peak_sentence

    s = peak_sentence("accel z", "m/s^2", -2.29, -4.13)
    assert "underestimates" in s and "45 % smaller" in s
    assert peak_error_percent(-2.29, -4.13) == pytest.approx(-44.6, abs=0.1)
    assert "overestimates" in peak_sentence("accel z", "m/s^2", 5.37, 4.1)
    assert "opposite sign" in peak_sentence("gyro y", "rad/s", 0.1, -0.2)


def _spec(name, kind, lo, hi, transform="log"):
    from halfcar.calibration.problem import ParamSpec

    return ParamSpec(name, kind, (lo * hi) ** 0.5 if transform == "log" else 0.0, lo, hi,
                     transform, unit="Hz" if name == "sensor_cutoff" else "N/m")


def test_fit_trust_names_loose_parameters_values_on_a_bound_and_unexplained_channels():
    from halfcar.calibration.fit import fit_trust

    res = SimpleNamespace(
        specs=[_spec("kfs", "vehicle", 25e3, 4e5), _spec("bf", "vehicle", 1e3, 2e4),
               _spec("sensor_cutoff", "nuisance", 2.0, 200.0)],
        values=np.array([1e5, 5e3, 2.0]), std_errors=np.array([3.7e5, 1e3, 0.1]),
        fit_percent=[{"accel_z": 7.0}], problem=None, noise=[])
    tr = fit_trust(res)
    assert tr["level"] == "low" and list(tr["unpinned"]) == ["kfs"]
    assert [b["name"] for b in tr["at_bound"]] == ["sensor_cutoff"]
    s = tr["statement"]
    assert "does not pin down kfs (standard error 370 %)" in s
    assert "sensor_cutoff = 2 Hz sits on its lower bound" in s and "accel_z 7" in s
    res.values, res.std_errors, res.fit_percent = (np.array([1e5, 5e3, 20.0]),
                                                   np.array([1e3, 100.0, 1.0]),
                                                   [{"accel_z": 90.0}])
    assert fit_trust(res)["level"] == "ok"


def test_fit_cli_ends_with_low_trust_when_the_model_cannot_follow_the_drive(tmp_path, capsys):
    # the bundled drive was driven at 2.78 m/s; stated at 8 m/s the model (speed scale bounded
    # to 0.8-1.25) cannot follow it: the fit converges, and says it is not to be believed
    sc = tmp_path / "fast.yaml"
    sc.write_text(SCENARIO.read_text().replace("speed: 2.7777777777777777", "speed: 8.0"))
    rc = main(["fit", str(BAG), "--scenario", str(sc), "--params", "kfs,krs,bf,br",
               "--json", str(tmp_path / "f.json")])
    out = capsys.readouterr().out.strip().splitlines()
    d = json.loads((tmp_path / "f.json").read_text())
    assert rc == 0 and d["trust"]["level"] == "low"
    last = next(ln for ln in reversed(out) if not ln.startswith("[fit]"))
    assert last.startswith("LOW TRUST: the model explains little of the drive (fit % gyro_y")
    assert "noise limit" in last
    # the true speed: the same drive pins everything down
    rc = main(["fit", str(BAG), "--scenario", str(SCENARIO), "--params", "kfs,krs,bf,br"])
    assert rc == 0 and capsys.readouterr().out.strip().splitlines()[-1].startswith("trust: ")


def test_compare_trust_flags_a_channel_the_model_misses_not_a_noisy_one():
    from halfcar.analysis.compare import compare_trust

    ch = {"accel_x": {"fit_percent": 30.0, "noise_limited_fit_percent": 25.0},
          "accel_z": {"fit_percent": 20.0, "noise_limited_fit_percent": 90.0}}
    tr = compare_trust(ch, [{"name": "sensor_cutoff[0]", "value": 2.0, "side": "lower",
                             "unit": "Hz"}])
    assert tr["level"] == "low" and list(tr["low_fit"]) == ["accel_z"]
    assert "sensor_cutoff[0] = 2 Hz sits on its lower bound" in tr["statement"]
    assert compare_trust({"accel_x": ch["accel_x"]})["level"] == "ok"


# -- 5. a fitted vehicle reused on its own drive ----------------------------------------------
def test_compare_vehicle_after_fit_uses_the_fits_alignment(gyro_bags, tmp_path, capsys):
    bag = gyro_bags["absent"]
    veh = tmp_path / "v.yaml"
    assert main(["fit", str(bag), "--scenario", str(SCENARIO), "--params", "kfs,bf",
                 "-o", str(veh)]) == 0
    from halfcar.io.scenario import load_alignment

    (al,) = load_alignment(veh)
    capsys.readouterr()
    assert main(["compare", str(bag), "--scenario", str(SCENARIO), "--vehicle", str(veh),
                 "--out", str(tmp_path / "c")]) == 0
    out = capsys.readouterr().out
    assert "alignment of absent from" in out and "aligning the model" not in out
    rep = json.loads((tmp_path / "c" / "compare.json").read_text())
    assert rep["nuisance"]["t_bump"] == pytest.approx(al["nuisance"]["t_bump"], abs=1e-9)


def test_fit_events_skips_and_lists_the_events_that_do_not_align(capsys):
    from halfcar.calibration.measured_drive import drive_from_imu
    from halfcar.cli.fit import _aligned_events
    from halfcar.io.scenario import load_scenario
    from halfcar.loop.experiment import Experiment

    sc = load_scenario(SCENARIO)
    imu = read_imu(BAG)
    good = drive_from_imu(imu, sc.speed, name="event 0")
    rng = np.random.default_rng(1)
    # a stretch of road without the bump: noise only, nothing to align with
    quiet = make_imu_series(imu.t, np.tile([0, 0, G], (len(imu), 1))
                            + rng.normal(0, 0.03, (len(imu), 3)), None, None, "base_link", {})
    bad = drive_from_imu(quiet, sc.speed, name="event 1")
    exp = _aligned_events(Experiment.from_scenario([bad, good], sc))
    assert [d.name for d in exp.drives] == ["event 0"] and "t_bump" in exp.nuisance[0]
    assert not any(str(u).startswith("event 1:") for u in exp.used)
    out = capsys.readouterr().out
    assert "skipped event 1:" in out and "fitting 1 of 2 events" in out


# -- 6. the MCAP view, read back with the mcap package's own reader ---------------------------
def _read_mcap(path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        r = make_reader(f)
        topics, times, msgs = {}, {}, {}
        for schema, channel, message in r.iter_messages():
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            m = json.loads(message.data)
            assert m["timestamp"]["sec"] * 10**9 + m["timestamp"]["nsec"] == message.log_time
            topics.setdefault(channel.topic, []).append(m)
            times.setdefault(channel.topic, []).append(message.log_time)
        msgs = {k: v for k, v in topics.items()}
    return msgs, {k: np.asarray(v) for k, v in times.items()}


def test_compare_mcap_holds_every_channel_on_the_bags_clock(tmp_path, capsys):
    mc = tmp_path / "view.mcap"
    assert main(["compare", str(BAG), "--scenario", str(SCENARIO), "--out", str(tmp_path / "c"),
                 "--mcap", str(mc)]) == 0
    msgs, times = _read_mcap(mc)
    assert {"/measured", "/model", "/residual", "/road", "/imu", "/estimate"} <= set(msgs)
    imu = read_imu(BAG)
    stamps = imu.meta["stamp_ns"]
    for topic in ("/measured", "/model", "/residual", "/imu", "/estimate"):
        # one clock: every topic's log times are the bag's own IMU stamps
        assert np.isin(times[topic], stamps).all(), topic
    np.testing.assert_array_equal(times["/imu"], stamps)
    meas = {k: np.array([m[k] for m in msgs["/measured"]]) for k in ("accel_x", "accel_z",
                                                                   "gyro_y")}
    idx = np.searchsorted(stamps, times["/measured"])
    np.testing.assert_allclose(meas["accel_z"], imu.accel[idx, 2])
    np.testing.assert_allclose(meas["gyro_y"], imu.gyro[idx, 1])
    model = np.array([m["accel_z"] for m in msgs["/model"]])
    res = np.array([m["accel_z"] for m in msgs["/residual"]])
    np.testing.assert_allclose(res, meas["accel_z"] - model, atol=1e-12)
    est_p = np.array([m["pitch_rep103_rad"] for m in msgs["/estimate"]])
    assert np.all(np.isfinite(est_p)) and np.ptp(est_p) > 0


def test_estimate_mcap_and_layout_name_topics_that_exist(tmp_path):
    mc = tmp_path / "e.mcap"
    assert main(["estimate", str(BAG), "-o", str(tmp_path / "e.csv"), "--mcap", str(mc)]) == 0
    msgs, times = _read_mcap(mc)
    assert {"/imu", "/estimate", "/truth"} <= set(msgs)
    np.testing.assert_array_equal(times["/imu"], times["/estimate"])
    # the Foxglove layout in docs/ plots topics and fields these files really hold
    layout = json.loads((ROOT / "docs" / "foxglove_layout.json").read_text())
    paths = [p["value"] for cfg in layout["configById"].values() for p in cfg.get("paths", [])]
    assert paths
    for p in paths:
        topic, field = p.split(".", 1)
        assert topic in {"/measured", "/model", "/residual", "/road", "/imu", "/estimate",
                         "/truth"}, p
        if topic in msgs:
            assert field in msgs[topic][0], p


def test_write_mcap_orders_every_topic_on_one_clock_and_writes_nan_as_null(tmp_path):
    from mcap.reader import make_reader

    from halfcar.reports.mcapview import Topic, write_mcap

    off = 1765627200 * 10**9
    a = Topic("/a", [0.0, 0.02, 0.04], {"x": [1.0, np.nan, 3.0]})
    b = Topic("/b", [0.01, 0.03], {"y": [5.0, 6.0]}, units={"y": "m"})
    p = write_mcap(tmp_path / "v.mcap", [a, b], offset_ns=off, metadata={"source": "test"})
    with open(p, "rb") as f:
        r = make_reader(f)
        got = [(c.topic, m.log_time, json.loads(m.data)) for _, c, m in r.iter_messages()]
        meta = {m.name: m.metadata for m in r.iter_metadata()}
    assert [g[0] for g in got] == ["/a", "/b", "/a", "/b", "/a"]  # one clock, time order
    assert [g[1] - off for g in got] == [0, 10**7, 2 * 10**7, 3 * 10**7, 4 * 10**7]
    assert got[2][2]["x"] is None and got[4][2]["x"] == 3.0
    assert meta["halfcar"]["source"] == "test"
