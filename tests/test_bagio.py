"""rosbag2 I/O without DDS: round trips in both storages, conventions, bad bags."""

import shutil
import subprocess
import sys

import numpy as np
import pytest

from halfcar.io import bag_format, bag_read, bag_repair, bag_write, series
from halfcar.io.bag_format import BagError
from halfcar.io.bag_read import read_imu, read_truth
from halfcar.io.bag_write import write_imu_bag
from halfcar.sim import truth as sim_truth
from halfcar.sim.imu import PHONE_NOISE, ImuMount, ImuSeries, synthesize_imu
from halfcar.sim.solver import simulate


@pytest.fixture(scope="module")
def drive():
    r = simulate(duration=4.0)
    mount = ImuMount(position=(0.4, 0.1, 0.3), rpy=(0.02, -0.05, 0.3))
    imu, _ = synthesize_imu(r, 20.0, mount=mount, noise=PHONE_NOISE, with_orientation=True,
                            seed=3, frame_id="phone")
    truth = sim_truth.truth_from_response(r, imu.t, mount)
    return r, imu, truth, mount


def _exact(a, b):
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape
    assert a.tobytes() == b.tobytes()  # bit-exact, NaN-safe


@pytest.mark.parametrize("storage", bag_format.STORAGES)
def test_round_trip_is_bit_exact(tmp_path, drive, storage):
    _, imu, truth, _ = drive
    plain = ImuSeries(imu.t[::2], imu.accel[::2] * 0.5, imu.gyro[::2], None, "imu2")
    bag = write_imu_bag(tmp_path / "b", imu, storage=storage, extra={"/imu2": plain},
                        truth=truth)
    assert bag_read.bag_info(bag).storage == storage
    back = read_imu(bag, "/imu")
    _exact(back.accel, imu.accel)
    _exact(back.gyro, imu.gyro)
    _exact(back.orientation, imu.orientation)
    assert back.frame_id == "phone"
    # stamps are integer nanoseconds: t is rounded to the nearest one
    _exact(back.meta["stamp_ns"], np.rint(imu.t * 1e9).astype(np.int64))
    assert np.max(np.abs(back.t - imu.t)) <= 0.5e-9 + 1e-15
    _exact(back.meta["bag_time_ns"], back.meta["stamp_ns"])
    # the noise model becomes the diagonal covariance
    cov = back.meta["covariance"]
    _exact(cov["linear_acceleration"][:, [0, 4, 8]], np.full((len(imu), 3), 0.03 ** 2))
    _exact(cov["angular_velocity"][:, [0, 4, 8]], np.full((len(imu), 3), 0.003 ** 2))
    assert np.all(cov["orientation"] == 0.0)

    other = read_imu(bag, "imu2")  # relative names are accepted
    assert other.orientation is None
    assert np.all(other.meta["covariance"]["orientation"][:, 0] == -1.0)
    _exact(other.accel, plain.accel)

    tr = read_truth(bag)
    for name in ("pitch", "pitch_rate", "pitch_acceleration", "heave_velocity",
                 "heave_acceleration", "travel", "travel_rate", "imu_acceleration"):
        _exact(getattr(tr, name), getattr(truth, name))
    _exact(tr.t, back.t)

    # a second write of what was read reproduces every field, times included
    bag2 = write_imu_bag(tmp_path / "c", back, storage=storage)
    again = read_imu(bag2)
    for name in ("t", "accel", "gyro", "orientation"):
        _exact(getattr(again, name), getattr(back, name))
    for k in cov:
        _exact(again.meta["covariance"][k], cov[k])
    _exact(again.meta["bag_time_ns"], back.meta["bag_time_ns"])


def test_messages_are_in_bag_time_order_and_receive_time_is_the_bag_time(tmp_path, drive):
    _, imu, truth, _ = drive
    late = imu.t + 0.0123  # received 12.3 ms after sampling
    bag = write_imu_bag(tmp_path / "b", imu, truth=truth, receive_time=late)
    back = read_imu(bag)
    _exact(back.meta["bag_time_ns"], np.rint(late * 1e9).astype(np.int64))
    _exact(back.meta["stamp_ns"], np.rint(imu.t * 1e9).astype(np.int64))
    times = [tb for _, tb, _ in bag_read.iter_messages(bag, raw=True)]
    assert times == sorted(times)
    info = bag_read.bag_info(bag)
    assert info.message_count == 6 * len(imu)  # Imu + 5 truth topics
    assert info.start_ns == int(np.rint(imu.t[0] * 1e9))
    assert info.end_ns == int(np.rint(late[-1] * 1e9))
    assert {t.name: t.count for t in info.topics}["/imu"] == len(imu)


def test_epoch_stamps_keep_nanoseconds(tmp_path):
    t0 = 1_765_000_000_123_456_789  # an epoch stamp, beyond float seconds' resolution
    n = 5
    imu = ImuSeries(np.arange(n) * 0.1, np.tile([0, 0, 9.81], (n, 1)), np.zeros((n, 3)),
                    meta={"time_offset_ns": t0})
    bag = write_imu_bag(tmp_path / "b", imu)
    back = read_imu(bag)
    _exact(back.meta["stamp_ns"], t0 + np.arange(n) * 100_000_000)
    assert back.meta["time_offset_ns"] == t0 // 10**9 * 10**9
    assert back.t[0] == pytest.approx(0.123456789, abs=1e-12)


def test_truth_topics_are_the_simulator_nodes_with_rep103_signs(tmp_path, drive):
    r, imu, truth, mount = drive
    bag = write_imu_bag(tmp_path / "b", imu, truth=truth)
    types = {t.name: t.msgtype for t in bag_read.bag_info(bag).topics}
    assert types == {"/imu": "sensor_msgs/msg/Imu",
                     "/truth/pitch": "geometry_msgs/msg/Vector3Stamped",
                     "/truth/twist": "geometry_msgs/msg/TwistStamped",
                     "/truth/vertical_acceleration": "geometry_msgs/msg/AccelStamped",
                     "/truth/travel": "sensor_msgs/msg/JointState",
                     "/truth/imu_acceleration": "geometry_msgs/msg/AccelStamped"}

    def msgs(topic):
        return [m for _, m in bag_read.read_topic(bag, topic)[1]]

    def at(y):
        return np.interp(imu.t, r.t, y)

    # the bag carries REP-103 angles: minus the model's nose-up pitch and its rates
    p = msgs("/truth/pitch")
    np.testing.assert_allclose([m.vector.y for m in p], -at(r.pitch[0]), atol=1e-12)
    assert all(m.vector.x == 0 and m.vector.z == 0 and m.header.frame_id == "base_link"
               for m in p)
    tw = msgs("/truth/twist")
    np.testing.assert_allclose([m.twist.angular.y for m in tw], -at(r.pitch_rate[0]),
                               atol=1e-12)
    np.testing.assert_allclose([m.twist.linear.z for m in tw], at(r.heave_velocity[0]),
                               atol=1e-12)
    va = msgs("/truth/vertical_acceleration")
    np.testing.assert_allclose([m.accel.linear.z for m in va], at(r.heave_acceleration[0]),
                               atol=1e-9)
    np.testing.assert_allclose([m.accel.angular.y for m in va], -at(r.pitch_acceleration[0]),
                               atol=1e-9)
    tr = msgs("/truth/travel")
    assert list(tr[0].name) == ["front_suspension", "rear_suspension"]
    np.testing.assert_allclose([m.position[1] for m in tr], at(r.travel[0, :, 1]), atol=1e-12)
    # travel rate is the time derivative of travel
    dtr = np.gradient(r.travel[0, :, 0], r.t)
    np.testing.assert_allclose([m.velocity[0] for m in tr], at(dtr),
                               atol=2e-3 * np.max(np.abs(dtr)))
    # at the IMU point the vertical acceleration adds the lever arm, x * pitch acceleration
    # to first order (the 0.3 m height adds second-order terms of ~1 %; the x term is ~20 %)
    acc_z = [m.accel.linear.z for m in msgs("/truth/imu_acceleration")]
    lever = at(r.acceleration_at(mount.position[0])[0])
    heave = at(r.heave_acceleration[0])
    assert np.max(np.abs(lever - heave)) > 0.1 * np.max(np.abs(lever))
    np.testing.assert_allclose(acc_z, lever, atol=0.01 * np.max(np.abs(lever)))


def test_topic_selection_errors_name_the_topic_and_list_the_present_ones(tmp_path, drive):
    _, imu, truth, _ = drive
    two = write_imu_bag(tmp_path / "two", imu, extra={"/imu_b": imu})
    with pytest.raises(BagError, match=r"2 sensor_msgs/msg/Imu topics \(/imu, /imu_b\)"):
        read_imu(two)
    with pytest.raises(BagError, match=r"topic /nope not in the bag; topics present: /imu "
                                       r"\(sensor_msgs/msg/Imu\), /imu_b"):
        read_imu(two, "/nope")
    only_truth = bag_write.write_bag(tmp_path / "t", bag_write.truth_messages(truth))
    with pytest.raises(BagError, match="no sensor_msgs/msg/Imu topic.*/truth/pitch"):
        read_imu(only_truth)
    with pytest.raises(BagError, match="/truth/pitch is geometry_msgs/msg/Vector3Stamped"):
        read_imu(only_truth, "/truth/pitch")
    with pytest.raises(BagError, match="ground-truth topic /truth/pitch"):
        read_truth(two)


@pytest.mark.parametrize("storage", bag_format.STORAGES)
def test_truncated_bag_is_reported_with_its_file(tmp_path, drive, storage):
    _, imu, _, _ = drive
    bag = write_imu_bag(tmp_path / "b", imu, storage=storage)
    (data,) = [p for p in bag.iterdir() if p.suffix in (".db3", ".mcap")]
    raw = data.read_bytes()
    data.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(BagError, match=str(bag)) as err:
        read_imu(bag)
    assert "truncated or corrupt" in str(err.value)


def test_garbage_and_missing_bags(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothere"):
        read_imu(tmp_path / "nothere")
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    with pytest.raises(BagError, match=f"{bad}: not a readable rosbag2"):
        bag_read.bag_info(bad)
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 40)
    with pytest.raises(BagError, match="junk.mcap"):
        read_imu(junk)


def test_existing_output_is_not_overwritten_unless_asked(tmp_path, drive):
    _, imu, _, _ = drive
    bag = write_imu_bag(tmp_path / "b", imu)
    with pytest.raises(BagError, match="exists already"):
        write_imu_bag(bag, imu)
    write_imu_bag(bag, imu.slice(slice(0, 3)), overwrite=True)
    assert len(read_imu(bag)) == 3
    keep = tmp_path / "notabag"
    keep.mkdir()
    (keep / "precious.txt").write_text("x")
    with pytest.raises(BagError, match="not a rosbag2 directory"):
        write_imu_bag(keep, imu, overwrite=True)
    assert (keep / "precious.txt").exists()


def test_bad_sample_times_are_refused(tmp_path):
    imu = ImuSeries([0.0, np.nan], np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"t\[1\] is nan"):
        write_imu_bag(tmp_path / "b", imu)
    assert not (tmp_path / "b").exists()
    neg = ImuSeries([-1.0, 0.0], np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="negative ROS stamp"):
        write_imu_bag(tmp_path / "c", neg)


@pytest.mark.parametrize("src,dst", [("sqlite3", "mcap"), ("mcap", "sqlite3")])
def test_convert_copies_bytes_and_times_unchanged(tmp_path, drive, src, dst):
    _, imu, truth, _ = drive
    a = write_imu_bag(tmp_path / "a", imu, storage=src, truth=truth)
    b = bag_repair.convert_bag(a, tmp_path / "b", dst)
    assert bag_read.bag_info(b).storage == dst
    ra = [(c.topic, c.msgtype, t, d) for c, t, d in bag_read.iter_messages(a, raw=True)]
    rb = [(c.topic, c.msgtype, t, d) for c, t, d in bag_read.iter_messages(b, raw=True)]
    assert ra == rb


def test_rosbags_cdr_is_what_rclpy_serializes(drive):
    # In a subprocess: rclpy's serializer loads the typesupport without starting DDS.
    code = r"""
import numpy as np
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Imu
from geometry_msgs.msg import Vector3Stamped
from halfcar.io import bag_format, bag_read, bag_write
from halfcar.sim import truth
from halfcar.sim.imu import ImuSeries
rng = np.random.default_rng(7)
ts = bag_format.typestore()
n = 20
q = rng.normal(size=(n, 4)); q /= np.linalg.norm(q, axis=1, keepdims=True)
for frame in ("imu", "imu_link_xy", "phone"):  # 3 and 11 chars: no padding after the string
    for ori in (q, None):
        s = ImuSeries(np.sort(rng.uniform(0, 1e4, n)), rng.normal(size=(n, 3)),
                      rng.normal(size=(n, 3)), ori, frame)
        _, fast = bag_write.imu_cdr(s)  # the vectorised bytes the bags hold
        for k, (stamp, m) in enumerate(bag_write.imu_messages(s)):
            ours = bytes(ts.serialize_cdr(m, bag_format.IMU_TYPE))
            assert fast[k] == ours
            r = Imu()
            r.header.stamp.sec, r.header.stamp.nanosec = divmod(stamp, 10**9)
            r.header.frame_id = frame
            o = m.orientation
            r.orientation.x, r.orientation.y, r.orientation.z, r.orientation.w = o.x, o.y, o.z, o.w
            for f in ("linear_acceleration", "angular_velocity"):
                v = getattr(m, f)
                getattr(r, f).x, getattr(r, f).y, getattr(r, f).z = v.x, v.y, v.z
            r.orientation_covariance = m.orientation_covariance.tolist()
            r.angular_velocity_covariance = m.angular_velocity_covariance.tolist()
            r.linear_acceleration_covariance = m.linear_acceleration_covariance.tolist()
            theirs = serialize_message(r)
            assert deserialize_message(ours, Imu) == r
            if len(frame) % 8 == 3:
                assert ours == theirs, (frame, ours.hex(), theirs.hex())
            else:  # rclpy leaves alignment padding uninitialised; the rest must agree
                L = len(frame)
                pad = range(17 + L, -(-(13 + L) // 8) * 8 + 4)
                keep = [i for i in range(len(ours)) if i not in pad]
                assert len(ours) == len(theirs)
                assert bytes(ours[i] for i in keep) == bytes(theirs[i] for i in keep)
            back = ts.deserialize_cdr(theirs, bag_format.IMU_TYPE)
            assert back.linear_acceleration.z == m.linear_acceleration.z
from geometry_msgs.msg import AccelStamped, TwistStamped
from sensor_msgs.msg import JointState
classes = {"geometry_msgs/msg/Vector3Stamped": Vector3Stamped,
           "geometry_msgs/msg/TwistStamped": TwistStamped,
           "geometry_msgs/msg/AccelStamped": AccelStamped, "sensor_msgs/msg/JointState": JointState}
t = truth.TruthSeries([0.5], [0.01], [0.02], [0.03], [0.04], [0.05], [[0.06, 0.07]],
                      [[0.08, 0.09]], [[1.0, 2.0, 3.0]], frame_id="odo")  # 3 chars: no padding
for topic, mt, stamp, m in bag_write.truth_messages(t):
    ours = bytes(ts.serialize_cdr(m, mt))
    r = deserialize_message(ours, classes[mt])
    if mt != "sensor_msgs/msg/JointState":  # its joint-name strings leave padding
        assert serialize_message(r) == ours, topic
    back = bag_read.deserialize(serialize_message(r), mt)  # rclpy may pad the tail more
    assert ts.serialize_cdr(back, mt) == ours, topic
# a bag of what the simulator node sends (rclpy bytes) reads back as the same truth
from rosbags.rosbag2 import Writer
import tempfile, pathlib
d = pathlib.Path(tempfile.mkdtemp()) / "node"
with Writer(d, version=9) as w:
    conns = {}
    for topic, mt, stamp, m in bag_write.truth_messages(t):
        c = conns.get(topic) or w.add_connection(topic, mt, typestore=ts)
        conns[topic] = c
        w.write(c, stamp, serialize_message(deserialize_message(bytes(ts.serialize_cdr(m, mt)),
                                                                  classes[mt])))
back = bag_read.read_truth(d)
for f in ("pitch", "pitch_rate", "pitch_acceleration", "heave_velocity", "heave_acceleration",
          "travel", "travel_rate", "imu_acceleration"):
    assert np.array_equal(getattr(back, f), getattr(t, f)), f
print("ok")
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


def test_bag_core_and_importers_never_import_rclpy():
    code = ("import sys, halfcar.io.bag_read as b, halfcar.io.bag_play, halfcar.sim.drive_recipe, "
            "halfcar.io.importers; "
            "import halfcar.io.importers.matlab_mobile, halfcar.io.importers.sensor_logger, "
            "halfcar.io.importers.phyphox; from halfcar.cli import build_parser; build_parser(); "
            "b.typestore(); sys.exit(1 if 'rclpy' in sys.modules else 0)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_copied_bag_directory_still_reads(tmp_path, drive):
    # a bag is a directory: moving it keeps it readable (paths in metadata are relative)
    _, imu, _, _ = drive
    bag = write_imu_bag(tmp_path / "a", imu)
    moved = shutil.copytree(bag, tmp_path / "elsewhere" / "a")
    _exact(read_imu(moved).accel, imu.accel)


# -- vectorised CDR, absent channels, speed and GPS -------------------------------------------
@pytest.mark.parametrize("frame", ["", "a", "imu", "imu_link", "base_link_xy", "phone_frame_17ch"])
def test_vectorised_imu_cdr_is_rosbags_serialisation(drive, frame):
    _, imu, _, _ = drive
    ts = bag_format.typestore()
    for ori in (imu.orientation, None):
        for gyro in (imu.gyro, None):
            s = series.make_imu_series(imu.t, imu.accel, gyro, ori, frame, dict(imu.meta))
            stamps, fast = bag_write.imu_cdr(s)
            slow = [bytes(ts.serialize_cdr(m, bag_format.IMU_TYPE))
                    for _, m in bag_write.imu_messages(s)]
            assert fast == slow
            st, frames, vals = bag_format.decode_stamped(fast, 37)
            np.testing.assert_array_equal(st, stamps)
            assert frames == [frame]
            _exact(vals[:, 25:28], s.accel)


def test_absent_gyro_round_trip_and_a_partly_absent_one(tmp_path, drive):
    _, imu, _, _ = drive
    acc_only = series.make_imu_series(imu.t, imu.accel, None, None, "base_link")
    back = read_imu(write_imu_bag(tmp_path / "a", acc_only))
    assert back.gyro is None and back.orientation is None
    _exact(back.accel, imu.accel)
    # a bag where only some messages carry a gyro (e.g. a sensor that started late)
    ts = bag_format.typestore()
    _, blobs = bag_write.imu_cdr(imu)
    _, absent = bag_write.imu_cdr(series.make_imu_series(imu.t, imu.accel, None, imu.orientation,
                                                    imu.frame_id))
    half = len(imu) // 2
    recs = [("/imu", bag_format.IMU_TYPE, int(ns), absent[i] if i < half else blobs[i])
            for i, ns in enumerate(bag_format.seconds_to_ns(imu.t))]
    mixed = read_imu(bag_write.write_bag(tmp_path / "m", recs))
    valid = mixed.meta["gyro_valid"]
    np.testing.assert_array_equal(valid, np.arange(len(imu)) >= half)
    assert np.isnan(mixed.gyro[:half]).all()
    _exact(mixed.gyro[half:], imu.gyro[half:])
    # messages with different frame ids decode one by one, to the same values
    other = series.make_imu_series(imu.t, imu.accel, imu.gyro, imu.orientation, "other_frame")
    _, blobs2 = bag_write.imu_cdr(other)
    assert bag_format.decode_stamped(blobs[:3] + blobs2[3:6], 37) is None
    two = read_imu(bag_write.write_bag(tmp_path / "f", [
        ("/imu", bag_format.IMU_TYPE, int(ns), (blobs if i % 2 else blobs2)[i])
        for i, ns in enumerate(bag_format.seconds_to_ns(imu.t))]))
    _exact(two.gyro, imu.gyro)
    assert two.meta["frame_ids"] == sorted({imu.frame_id, "other_frame"})
    assert ts is bag_format.typestore()


def test_speed_and_fix_topics(tmp_path, drive):
    _, imu, _, _ = drive
    off = 1_765_627_200 * 10**9
    imu = series.make_imu_series(imu.t, imu.accel, imu.gyro, None, "base_link",
                                {"time_offset_ns": off})
    ts_ = np.arange(0.0, 4.0, 0.5) + 0.2
    speed = series.SpeedSeries(ts_, 10 + ts_, meta={"time_offset_ns": off})
    fix = series.FixSeries(ts_, np.full(ts_.size, 50.5), np.linspace(6.0, 6.001, ts_.size),
                          np.full(ts_.size, 180.0), np.tile(np.diag([9.0, 9.0, 25.0]).ravel(),
                                                            (ts_.size, 1)),
                          meta={"time_offset_ns": off})
    bag = write_imu_bag(tmp_path / "b", imu, extra={"/speed": speed, "/fix": fix})
    # the vectorised TwistStamped bytes are rosbags' serialisation of the same messages
    ts = bag_format.typestore()
    _, raw = bag_read.read_raw(bag, "/speed")
    assert [bytes(r) for r in raw] == [bytes(ts.serialize_cdr(m, bag_format.TWIST_STAMPED))
                                       for _, m in bag_write.speed_messages(speed)]
    t, v = bag_read.read_speed(bag)
    _exact(v, speed.speed)
    np.testing.assert_allclose(t, ts_, atol=1e-9)  # the IMU's time base
    got = bag_read.read_fix(bag)
    _exact(got.longitude, fix.longitude)
    _exact(got.position_covariance, fix.position_covariance)
    msg = next(m for c, _, m in bag_read.iter_messages(bag, ["/fix"]))
    assert msg.position_covariance_type == 2 and msg.status.service == 1
    with pytest.raises(BagError, match=r"topic /imu is sensor_msgs/msg/Imu; speed needs "
                                       r"geometry_msgs/msg/TwistStamped or nav_msgs/msg/Odometry"):
        bag_read.read_speed(bag, "/imu")
    # nav_msgs/Odometry (e.g. from a wheel-odometry node) is read the same way
    T = bag_format.typestore().types
    recs = []
    for k, ns in enumerate(bag_format.seconds_to_ns(ts_, off)):
        odo = T[bag_format.ODOMETRY](
            header=bag_format._header(int(ns), "odom"), child_frame_id="base_link",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](
                pose=T["geometry_msgs/msg/Pose"](
                    position=T["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
                    orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0,
                                                                  w=1.0)),
                covariance=np.zeros(36)),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](
                    linear=T["geometry_msgs/msg/Vector3"](x=float(speed.speed[k]), y=0.0,
                                                          z=0.0),
                    angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)),
                covariance=np.zeros(36)))
        recs.append(("/odom", bag_format.ODOMETRY, int(ns), odo))
    odo_bag = bag_write.write_bag(tmp_path / "o", recs)
    t2, v2 = bag_read.read_speed(odo_bag)
    _exact(v2, speed.speed)
    np.testing.assert_allclose(t2, ts_, atol=1e-9)  # no IMU: its own first whole second
    both = bag_write.write_bag(tmp_path / "two", recs + [
        ("/speed2", bag_format.TWIST_STAMPED, ns, m) for ns, m in bag_write.speed_messages(speed)])
    with pytest.raises(BagError, match="2 speed topics"):
        bag_read.read_speed(both)
    t3, v3 = bag_read.read_speed(both, "/odom")  # unpacks as (t, v)
    _exact(v3, speed.speed)


def test_batched_sqlite_write_is_the_same_bag(tmp_path, drive):
    _, imu, truth, _ = drive
    fast = write_imu_bag(tmp_path / "fast", imu, truth=truth)
    from rosbags.rosbag2 import Writer

    slow = tmp_path / "slow"
    ts = bag_format.typestore()
    with Writer(slow, version=bag_format.BAG_VERSION) as w:
        conns = {}
        for c, tb, data in bag_read.iter_messages(fast, raw=True):
            if c.topic not in conns:
                conns[c.topic] = w.add_connection(c.topic, c.msgtype, typestore=ts)
            w.write(conns[c.topic], tb, data)  # rosbags' own path, one INSERT per message
    a, b = bag_read.bag_info(fast), bag_read.bag_info(slow)
    assert (a.start_ns, a.end_ns, a.message_count) == (b.start_ns, b.end_ns, b.message_count)
    assert [(t.name, t.count) for t in a.topics] == [(t.name, t.count) for t in b.topics]
    ra = [(c.topic, t, d) for c, t, d in bag_read.iter_messages(fast, raw=True)]
    rb = [(c.topic, t, d) for c, t, d in bag_read.iter_messages(slow, raw=True)]
    assert ra == rb
