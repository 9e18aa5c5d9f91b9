"""Road events in long drives (halfcar.analysis.events), the speed profile, and `halfcar events`.

The drives come from bags/make_long_drive.py (its own road synthesis, event shapes,
braking dynamics and phone mount) and from halfcar.sim.drive_recipe (the project's standard
single-bump drive); the detector shares no code with either.
"""

import importlib.util
import json
import sys
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from halfcar.analysis.events import (
    event_drive,
    event_imu,
    find_events,
    has_gyro,
    match_truth,
    scan_events,
    select_events,
)
from halfcar.calibration.speed_profile import SpeedProfile, read_speed_profile
from halfcar.cli import main
from halfcar.sim.drive_recipe import DriveRecipe
from halfcar.sim.imu import ImuSeries

BAGS = Path(__file__).resolve().parents[1] / "bags"


def _load_generator():
    spec = importlib.util.spec_from_file_location("make_long_drive", BAGS / "make_long_drive.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


LD = _load_generator()
DURATION = 180.0


@pytest.fixture(scope="module")
def drive():
    imu, (ts, vs), truth = LD.simulate_long_drive(DURATION, 100.0, seed=7, n_events=5)
    return imu, SpeedProfile.from_samples(ts, vs, source="/speed"), truth


def _truth_times(truth):
    return [e["t_front_s"] for e in truth["events"]]


def _truth_ends(truth):
    return [e["t_front_end_s"] for e in truth["events"]]


def _allowed_false(duration):
    return int(np.ceil(duration / 600.0))  # <= 1 false event per 10 min


def _nearest(truth, t):
    return min(truth["events"], key=lambda e: abs(e["t_front_s"] - t))


def test_long_drive_events_with_speed_topic(drive):
    imu, profile, truth = drive
    events = find_events(imu, speed=profile)
    m = match_truth(events, _truth_times(truth), truth_ends=_truth_ends(truth))
    assert m["recall"] >= 0.95, m
    assert m["n_false"] <= _allowed_false(DURATION), m
    assert m["max_abs_time_error"] < 0.5  # from the start of the event (humps take longer)
    for e in events:
        te = _nearest(truth, e.time)
        assert e.speed_source == "speed topic"
        assert e.speed == pytest.approx(te["speed_mps"], rel=0.03)
        assert 0 < e.confidence <= 1
        a, b = e.window()
        assert a < te["t_front_s"] and b > te["t_rear_s"]
    # short events (bump, pothole) tell their sign
    for e in events:
        te = _nearest(truth, e.time)
        if te["kind"] in ("bump", "pothole"):
            assert e.sign == (1 if te["kind"] == "bump" else -1), (e, te)


def test_long_drive_accelerometer_only_and_axle_delay_speed(drive):
    imu, _, truth = drive
    no_gyro = ImuSeries(imu.t, imu.accel, np.full_like(imu.gyro, np.nan))
    assert not has_gyro(no_gyro)
    scan = scan_events(no_gyro)
    assert not scan.has_gyro
    assert any("no gyro" in n for n in scan.notes)
    m = match_truth(scan.events, _truth_times(truth), truth_ends=_truth_ends(truth))
    assert m["recall"] >= 0.95, m
    assert m["n_false"] <= _allowed_false(DURATION), m
    short = [(e, _nearest(truth, e.time)) for e in scan.events]
    short = [(e, te) for e, te in short if te["kind"] in ("bump", "pothole")]
    assert short
    for e, te in short:
        # the rear tyre meets the event wheelbase / v after the front
        assert e.rear_time - e.time == pytest.approx(te["t_rear_s"] - te["t_front_s"], abs=0.03)
        assert e.speed_source == "axle delay"
        assert e.speed == pytest.approx(te["speed_mps"], rel=0.12)


def test_scenario_speed_is_the_last_resort(drive):
    imu, _, truth = drive
    events = find_events(imu, scenario_speed=8.0)
    for e in events:
        if e.rear_time is None:
            assert e.speed == 8.0 and e.speed_source == "scenario"
        else:
            assert e.speed_source == "axle delay"


def test_rough_road_alone_gives_no_events():
    imu, _, truth = LD.simulate_long_drive(300.0, 100.0, seed=11, n_events=0)
    assert truth["events"] == []
    events = find_events(imu)
    assert len(events) <= _allowed_false(300.0), [e.time for e in events]


def test_single_bump_of_the_project_drive_generator():
    # halfcar.sim.drive_recipe: constant speed, paper's parabolic bump, IMU at 100 Hz, level at the
    # CoG
    imu, truth = DriveRecipe(speed=6.0, rate=100.0, noise="imu", seed=3,
                                            road={"type": "bump", "height": 0.04,
                                                  "width": 0.4, "start": 5.0}).simulate()
    events = find_events(imu)
    assert len(events) == 1
    (e,) = events
    # the solver puts the front tyre on the bump LEAD_TIME = 0.5 s after the start
    assert e.time == pytest.approx(imu.t[0] + 0.5, abs=0.1)
    assert e.speed == pytest.approx(6.0, rel=0.1)
    assert e.sign == 1 and e.kind == "bump"


def test_gaps_split_the_search_and_hold_no_event(drive):
    imu, profile, truth = drive
    cut = len(imu) // 2
    t = imu.t.copy()
    t[cut:] += 1e6  # a 10^6 s hole in the stamps
    holed = ImuSeries(t, imu.accel, imu.gyro)
    scan = scan_events(holed)
    assert len(scan.resample["gaps"]) == 1
    shifted = [tt if tt < imu.t[cut] else tt + 1e6 for tt in _truth_times(truth)]
    ends = [tt if tt < imu.t[cut] else tt + 1e6 for tt in _truth_ends(truth)]
    m = match_truth(scan.events, shifted, truth_ends=ends)
    assert m["recall"] >= 0.95 and m["n_false"] <= 1, m
    assert {e.segment for e in scan.events} == {0, 1}


def test_backward_and_duplicate_stamps_are_reported(drive):
    imu, profile, truth = drive
    t = imu.t.copy()
    t[[1000, 1001]] = t[[1001, 1000]]
    t[5000] = t[4999]
    scan = scan_events(ImuSeries(t, imu.accel, imu.gyro), speed=profile)
    assert scan.resample["n_backward"] == 1 and scan.resample["n_duplicate"] == 1
    assert match_truth(scan.events, _truth_times(truth),
                       truth_ends=_truth_ends(truth))["recall"] >= 0.95


def test_event_sub_drive_and_selection(drive):
    imu, profile, truth = drive
    events = find_events(imu, speed=profile)
    e = events[0]
    sub = event_imu(imu, e)
    a, b = e.window()
    assert sub.t.min() >= a and sub.t.max() <= b and len(sub) > 100
    d = event_drive(imu, e)
    assert set(d.channels) == {"accel_x", "accel_z", "gyro_y"}
    assert d.speed == e.speed
    d2 = event_drive(ImuSeries(imu.t, imu.accel, np.full_like(imu.gyro, np.nan)), e)
    assert set(d2.channels) == {"accel_x", "accel_z"}
    assert select_events(events, "all") == events
    assert select_events(events, "0,2") == [events[0], events[2]]
    assert select_events(events, 1) == [events[1]]
    with pytest.raises(ValueError, match="out of range"):
        select_events(events, str(len(events)))
    with pytest.raises(ValueError, match="'all' or indices"):
        select_events(events, "first")


def test_compare_on_an_event_finds_its_arrival(drive):
    from halfcar.analysis.compare import compare
    from halfcar.sim.imu import ImuMount
    from halfcar.vehicle.params import VehicleParams

    imu, profile, truth = drive
    e = next(ev for ev in find_events(imu, speed=profile)
             if _nearest(truth, ev.time)["kind"] == "bump")
    te = _nearest(truth, e.time)
    road = LD.event_road(LD.EventShape("bump", te["height_m"], te["width_m"], 5.0))
    mount = ImuMount(LD.MOUNT_POSITION, tuple(np.radians(LD.MOUNT_RPY_DEG)))
    r = compare(event_drive(imu, e), VehicleParams(), road, mount=mount)
    assert r.nuisance["t_bump"] == pytest.approx(te["t_front_s"], abs=0.05)
    assert r.channels["accel_z"]["fit_percent"] > 30


def test_memory_is_linear_in_the_samples():
    rng = np.random.default_rng(0)

    def peak(n):
        t = np.arange(n) / 400.0
        acc = rng.normal(0, 0.05, (n, 3)) + [0.0, 0.0, 9.81]
        imu = ImuSeries(t, acc, rng.normal(0, 0.003, (n, 3)))
        tracemalloc.start()
        find_events(imu)
        p = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        return p

    small, large = peak(120_000), peak(480_000)  # 5 and 20 minutes at 400 Hz
    assert large / small < 5.5  # linear; N x N would be 16
    # within what the budget check promises before allocating (events.BYTES_PER_SAMPLE)
    from halfcar.analysis.events import BYTES_PER_SAMPLE

    assert large < BYTES_PER_SAMPLE * 480_000


def test_refused_before_allocating_over_the_memory_budget(monkeypatch):
    from halfcar.common.budget import BudgetError

    n = 50_000
    imu = ImuSeries(np.arange(n) / 100.0, np.tile([0.0, 0.0, 9.81], (n, 1)), np.zeros((n, 3)))
    monkeypatch.setenv("HALFCAR_MEMORY_BUDGET", "1MB")
    with pytest.raises(BudgetError, match="find_events: 50000 IMU samples"):
        find_events(imu)


# -- speed profile -------------------------------------------------------------------------

def test_speed_profile_position_and_acceleration_closed_forms():
    t = np.linspace(0, 20, 201)
    const = SpeedProfile.from_samples(t, np.full_like(t, 7.5))
    np.testing.assert_allclose(const.position(t, x0=2.0), 2.0 + 7.5 * t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(const.acceleration(t), 0.0, atol=1e-12)
    ramp = SpeedProfile.from_samples(t, 3.0 + 0.8 * t)  # exact for a linear speed
    tq = np.linspace(0, 20, 777)
    np.testing.assert_allclose(ramp.position(tq), 3.0 * tq + 0.4 * tq ** 2, atol=1e-9)
    np.testing.assert_allclose(ramp.acceleration(tq), 0.8, atol=1e-9)
    np.testing.assert_allclose(ramp.time_at_position(3.0 * tq + 0.4 * tq ** 2), tq, atol=1e-9)
    # a sinusoidal speed: x = v0 t + A/w (1 - cos wt), a = A w cos wt (w well below 1/smoothing)
    v0, A, w = 9.0, 4.0, 2 * np.pi / 30.0
    ts = np.arange(0, 120, 0.1)
    sine = SpeedProfile.from_samples(ts, v0 + A * np.sin(w * ts))
    tq = np.linspace(1, 119, 500)
    np.testing.assert_allclose(sine.position(tq), v0 * tq + A / w * (1 - np.cos(w * tq)),
                               atol=2e-3)
    np.testing.assert_allclose(sine.acceleration(tq), A * w * np.cos(w * tq), atol=0.01)


def test_model_inputs_put_the_rear_tyre_a_wheelbase_behind():
    from halfcar.roads.profiles import ParabolicBump

    t = np.linspace(0, 10, 10001)
    prof = SpeedProfile.from_samples([0, 4, 10], [10.0, 4.0, 4.0])  # braking, then steady
    road = ParabolicBump(0.05, 0.4, 30.0)
    mi = prof.model_inputs(road, t, wheelbase=2.847)
    t_front = t[np.argmax(mi["u"][:, 0] > 0)]
    t_rear = t[np.argmax(mi["u"][:, 1] > 0)]
    # 28 m covered while braking (10 t - 0.75 t^2 at t = 4 s), then 4 m/s
    assert t_front == pytest.approx(4.0 + (30.0 - 28.0) / 4.0, abs=2e-3)
    assert t_rear == pytest.approx(4.0 + (32.847 - 28.0) / 4.0, abs=2e-3)
    assert mi["longitudinal_acceleration"][(t > 1) & (t < 3)] == pytest.approx(-1.5, abs=1e-6)


def test_speed_profile_follows_the_generators_braking(drive):
    _, profile, truth = drive
    sp = truth["speed_profile"]
    t, a_true = np.array(sp["t_s"]), np.array(sp["longitudinal_acceleration_mps2"])
    inner = (t > 2) & (t < DURATION - 2)
    err = profile.acceleration(t[inner]) - a_true[inner]
    assert np.sqrt(np.mean(err ** 2)) < 0.15  # noisy 10 Hz speed, 1 s smoothing
    assert np.max(np.abs(a_true)) > 1.0  # the drive does brake and accelerate


def test_speed_profile_checks_its_input():
    with pytest.raises(ValueError, match="speed must be >= 0"):
        SpeedProfile.from_samples([0, 1, 2], [1.0, -2.0, 3.0])
    with pytest.raises(ValueError, match="no finite samples"):
        SpeedProfile.from_samples([np.nan], [1.0])
    given_t, given_v = np.array([2.0, 0.0, 1.0, 1.0]), np.array([3.0, 1.0, 2.0, 9.0])
    p = SpeedProfile.from_samples(given_t, given_v)
    np.testing.assert_array_equal(p.t, [0.0, 1.0, 2.0])
    np.testing.assert_array_equal(p.speed, [1.0, 2.0, 3.0])  # first of a repeated stamp
    np.testing.assert_array_equal(given_t, [2.0, 0.0, 1.0, 1.0])  # caller's arrays untouched


# -- the bag and the command ---------------------------------------------------------------

@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    return LD.write_long_drive(tmp_path_factory.mktemp("ld"), 120.0, 100.0, seed=5)


def test_bag_has_imu_and_speed(bag):
    from halfcar.io.bag_read import bag_info, read_imu

    info = bag_info(bag["bag"])
    assert {t.name: t.msgtype for t in info.topics} == {
        "/imu": "sensor_msgs/msg/Imu", "/speed": "geometry_msgs/msg/TwistStamped"}
    imu = read_imu(bag["bag"])
    prof = read_speed_profile(bag["bag"], offset_ns=imu.meta["time_offset_ns"])
    truth = json.loads(bag["truth"].read_text())
    sp = truth["speed_profile"]
    np.testing.assert_allclose(prof.speed_at(sp["t_s"]), sp["speed_mps"], atol=0.2)


def test_events_command(bag, tmp_path, capsys):
    out = tmp_path / "events.json"
    rc = main(["events", str(bag["bag"]), "--scenario", str(bag["scenario"]), "--json", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "speed topic" in text and "/speed" in text
    d = json.loads(out.read_text())
    truth = json.loads(bag["truth"].read_text())
    found = [e["time"] for e in d["events"]]
    assert len(found) >= len(truth["events"]) >= 1
    for te in truth["events"]:
        assert min(abs(np.array(found) - te["t_front_s"])) < 0.3
    assert all(e["speed_source"] == "speed topic" for e in d["events"])
    assert d["resample"]["output_rate"] == pytest.approx(100.0, rel=0.01)
    # without the topic: the axle delay; an existing output needs --force
    rc = main(["events", str(bag["bag"]), "--no-speed-topic", "--no-gyro", "--json", str(out)])
    assert rc == 2
    assert "exists" in capsys.readouterr().err
    rc = main(["events", str(bag["bag"]), "--no-speed-topic", "--json", str(out), "--force"])
    assert rc == 0
    d = json.loads(out.read_text())
    assert {e["speed_source"] for e in d["events"]} <= {"axle delay", None}
    assert main(["events", str(tmp_path / "nope")]) == 2


@pytest.mark.parametrize("name", [
    pytest.param("suv_bump_10kmh", marks=pytest.mark.xfail(strict=True, reason=(
        "10 Hz through the phone's 20 Hz low-pass (bags rebuilt with PHONE_SENSOR): at 10 km/h "
        "the front crossing is weaker than the rear one and the axle-delay pairing takes the "
        "rear crossing (1.6 s) for the front; known limit below the analysis rate"))),
    "suv_bump_4p6kmh", "suv_bump_tilted_phone"])
def test_bundled_10hz_bags_hold_one_event(name):
    # 10 Hz is below the analysis rate (the impulsive band shrinks to 2-4.5 Hz), yet the
    # paper's bump is one event, met 0.5 s after the start (halfcar.sim.solver.LEAD_TIME)
    from halfcar.io.bag_read import read_imu
    from halfcar.io.scenario import load_scenario

    imu = read_imu(BAGS / name)
    sc = load_scenario(BAGS / f"{name}.scenario.yaml")
    events = find_events(imu, scenario_speed=sc.speed)
    assert len(events) == 1
    assert events[0].time == pytest.approx(imu.t[0] + 0.5, abs=0.2)


def test_long_drive_events_fit_and_compare_from_the_cli(bag, tmp_path, capsys):
    """Issue 10 item 8: events -> fit (one vehicle on two events jointly) -> compare one event,
    on the bag with its /speed topic; compare refuses several events."""
    import yaml

    sc = tmp_path / "s.yaml"
    data = yaml.safe_load(bag["scenario"].read_text())
    # the generator's scenario; its bump shape is the default parabolic one (the events differ:
    # their arrival is fitted per event, shape errors stay in the residual)
    sc.write_text(yaml.safe_dump(data))
    out = tmp_path / "veh.yaml"
    rc = main(["fit", str(bag["bag"]), "--scenario", str(sc), "--events", "0,1", "-o", str(out)])
    text = capsys.readouterr()
    assert rc == 0, text.err
    assert text.out.count("[events] event") == 2 and "speed topic" in text.out
    vehicle = yaml.safe_load(out.read_text())["vehicle"]
    assert all(v > 0 for v in vehicle.values())
    rc = main(["compare", str(bag["bag"]), "--scenario", str(sc), "--events", "0,1",
               "--out", str(tmp_path / "cmp")])
    assert rc == 2 and "give --event N" in capsys.readouterr().err
    rc = main(["compare", str(bag["bag"]), "--scenario", str(sc), "--event", "1",
               "--out", str(tmp_path / "cmp")])
    assert rc == 0, capsys.readouterr().err
    assert (tmp_path / "cmp").is_dir()
