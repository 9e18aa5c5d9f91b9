"""``halfcar bag play`` and ``record`` over DDS (localhost, per-worker domain)."""

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from halfcar.io import bag_read, bag_write
from halfcar.sim import truth as sim_truth
from halfcar.sim.imu import ImuSeries

rclpy = pytest.importorskip("rclpy")

from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402

HALFCAR = str(Path(sys.executable).parent / "halfcar")
RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
TIMEOUT = 90.0  # generous: the machine is shared


def _bag(tmp_path, n=30, rate=10.0, name="b"):
    rng = np.random.default_rng(5)
    t = 2.0 + np.arange(n) / rate
    acc = np.column_stack([rng.normal(0, 0.1, n), rng.normal(0, 0.1, n), 9.81 + np.arange(n)])
    imu = ImuSeries(t, acc, rng.normal(0, 0.01, (n, 3)), None, "phone")
    truth = sim_truth.TruthSeries(t, np.arange(n) * 1e-3, np.zeros(n), np.zeros(n), np.zeros(n),
                              np.zeros(n), np.zeros((n, 2)), np.zeros((n, 2)))
    return bag_write.write_imu_bag(tmp_path / name, imu, truth=truth), imu


class Listener:
    """A node in its own context that collects messages."""

    def __init__(self, subs):
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node("test_listener", context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.got = {topic: [] for topic, _ in subs}
        for topic, cls in subs:
            self.node.create_subscription(cls, topic, self.got[topic].append, RELIABLE)

    def spin_until(self, cond, proc=None, timeout=TIMEOUT):
        deadline = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > deadline:
                out = proc.communicate(timeout=5) if proc and proc.poll() is not None else ""
                raise AssertionError(f"timed out; got { {k: len(v) for k, v in self.got.items()} }"
                                     f"; player: {out}")
            self.ex.spin_once(timeout_sec=0.05)

    def close(self):
        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


def _start(*args):
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    return subprocess.Popen([HALFCAR, "bag", *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)


def _finish(proc):
    out, err = proc.communicate(timeout=TIMEOUT)
    assert proc.returncode == 0, err
    return out


def test_play_remaps_paces_in_order_and_publishes_clock(tmp_path):
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Imu

    bag, imu = _bag(tmp_path)
    lis = Listener([("/phone/imu", Imu), ("/clock", Clock)])
    try:
        proc = _start("play", bag, "--rate", "20", "--topics", "/imu", "--remap",
                      "/imu:=/phone/imu", "--clock", "200", "--wait-for-subscribers", "1")
        lis.spin_until(lambda: len(lis.got["/phone/imu"]) == len(imu), proc)
        out = _finish(proc)
        lis.spin_until(lambda: lis.got["/clock"] and _ns(lis.got["/clock"][-1].clock)
                       == int(round(imu.t[-1] * 1e9)), proc)
    finally:
        lis.close()
    assert f"played {len(imu)} messages" in out
    msgs = lis.got["/phone/imu"]
    # nothing lost, nothing reordered, every field as in the bag
    np.testing.assert_array_equal([_ns(m.header.stamp) for m in msgs],
                                  np.rint(imu.t * 1e9).astype(np.int64))
    np.testing.assert_array_equal([m.linear_acceleration.z for m in msgs], imu.accel[:, 2])
    assert all(m.orientation_covariance[0] == -1.0 for m in msgs)
    assert {m.header.frame_id for m in msgs} == {"phone"}
    clock = np.array([_ns(c.clock) for c in lis.got["/clock"]])
    assert np.all(np.diff(clock) >= 0)  # /clock never runs backwards
    assert clock.min() >= int(round(imu.t[0] * 1e9)) and clock.max() == int(round(imu.t[-1] * 1e9))


def _ns(stamp):
    return int(stamp.sec) * 10**9 + int(stamp.nanosec)


def test_play_window_into_record_gives_the_same_bytes(tmp_path):
    bag, imu = _bag(tmp_path, n=40)
    info = bag_read.bag_info(bag)
    start = info.start_ns + int(1.0e9)
    stop = start + int(1.5e9)
    want = [(c.topic, d) for c, tb, d in bag_read.iter_messages(bag, raw=True)
            if start <= tb < stop]
    assert 0 < len(want) < info.message_count
    rec = _start("record", "-o", tmp_path / "rec", "--topics", *[t.name for t in info.topics],
                 "--count", len(want), "--wait-timeout", TIMEOUT)
    play = _start("play", bag, "--rate", "10", "--start-offset", "1.0", "--duration", "1.5",
                  "--wait-for-subscribers", "1", "--wait-timeout", TIMEOUT)
    _finish(play)
    _finish(rec)
    got = [(c.topic, d) for c, tb, d in bag_read.iter_messages(tmp_path / "rec", raw=True)]
    assert sorted(got) == sorted(want)
    # per topic the order is kept; the recorder stamps receive times
    for topic in {t for t, _ in want}:
        assert [d for t, d in got if t == topic] == [d for t, d in want if t == topic]
    rec_times = [tb for _, tb, _ in bag_read.iter_messages(tmp_path / "rec", raw=True)]
    assert rec_times == sorted(rec_times) and rec_times[0] > info.end_ns


def test_start_paused_waits_for_resume_and_loops(tmp_path):
    from sensor_msgs.msg import Imu
    from std_srvs.srv import Trigger

    bag, imu = _bag(tmp_path, n=8)
    lis = Listener([("/imu", Imu)])
    try:
        proc = _start("play", bag, "--rate", "50", "--topics", "/imu", "--start-paused",
                      "--loop", "--loops", "2", "--node-name", "paused_player",
                      "--wait-for-subscribers", "1")
        cli = lis.node.create_client(Trigger, "/paused_player/resume")
        lis.spin_until(lambda: cli.service_is_ready(), proc)
        pub_seen = lis.node.get_publishers_info_by_topic
        lis.spin_until(lambda: len(pub_seen("/imu")) > 0, proc)
        t_end = time.monotonic() + 0.5  # paused: nothing may arrive meanwhile
        lis.spin_until(lambda: time.monotonic() > t_end)
        assert lis.got["/imu"] == []
        fut = cli.call_async(Trigger.Request())
        lis.spin_until(fut.done, proc)
        assert fut.result().success
        lis.spin_until(lambda: len(lis.got["/imu"]) == 2 * len(imu), proc)
        _finish(proc)
    finally:
        lis.close()
    stamps = [_ns(m.header.stamp) for m in lis.got["/imu"]]
    one = list(np.rint(imu.t * 1e9).astype(np.int64))
    assert stamps == one + one  # --loops 2: the bag twice, in order


def test_play_errors_are_clean(tmp_path, capsys):
    from halfcar.cli import main

    bag, _ = _bag(tmp_path, n=3)
    # refused before DDS starts: in-process
    assert main(["bag", "play", str(bag), "--remap", "/nope:=/x"]) == 2
    assert "--remap: topic /nope is not in" in capsys.readouterr().err
    assert main(["bag", "play", str(bag), "--rate", "0"]) == 2
    assert "--rate must be > 0" in capsys.readouterr().err
    r = subprocess.run([HALFCAR, "bag", "play", str(bag), "--topics", "/imu",
                        "--wait-for-subscribers", "1", "--wait-timeout", "1"],
                       capture_output=True, text=True, timeout=TIMEOUT)
    assert r.returncode == 2 and "for 1 subscriber(s) on /imu" in r.stderr
