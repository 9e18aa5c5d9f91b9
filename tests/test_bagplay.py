"""Saying when messages were dropped: ``bag play``'s report and the estimator's count.

``halfcar.io.bag_play.PlayReport`` is what the player fills; over DDS, ``halfcar bag play``
says when it fell behind, and the estimator node counts, from the stamps, every sample
a sender dropped.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from halfcar.io import bag_write
from halfcar.io.bag_play import PlayReport
from halfcar.sim.imu import ImuSeries

HALFCAR = str(Path(sys.executable).parent / "halfcar")


def test_a_report_of_an_on_time_play_has_no_problem():
    r = PlayReport(requested_rate=2.0)
    for _ in range(100):
        r.sent(0.001)
    r.wall_s, r.bag_span_s = 5.0, 9.9  # 1.98x of 2x: within 5 %
    assert r.problems == []
    assert r.summary() == "published 100 messages in 5.0 s (1.98x the bag's time, 2x requested)"


def test_a_report_says_late_behind_failed_and_unacknowledged():
    r = PlayReport(requested_rate=10.0)
    for lateness in (0.0, 0.5, 0.02, 0.003):
        r.sent(lateness)
    r.failure("/imu", RuntimeError("publisher gone"))
    r.wall_s, r.bag_span_s = 4.0, 20.0  # 5x of 10x
    r.unacked.append("/phone/imu")
    text = "\n".join(r.problems)
    assert "1 message(s) could not be published (/imu: RuntimeError: publisher gone)" in text
    assert "played at 5x, 10x requested: the player fell behind" in text
    assert "2 of 4 messages were published more than 10 ms late (worst 500 ms)" in text
    assert "acknowledged by the subscribers of /phone/imu" in text
    assert r.late == 2 and r.max_late == pytest.approx(0.5)


def test_as_fast_as_possible_is_never_behind():
    r = PlayReport(requested_rate=math.inf)
    r.sent(0.0)
    r.wall_s, r.bag_span_s = 1.0, 0.5
    assert not r.behind and r.problems == []
    assert "as fast as possible" in r.summary()


def _bag(tmp_path, n, rate):
    t = 1.0 + np.arange(n) / rate
    acc = np.tile([0.0, 0.0, 9.81], (n, 1))
    return bag_write.write_imu_bag(tmp_path / "b", ImuSeries(t, acc, np.zeros((n, 3))))


def test_bag_play_says_it_fell_behind(tmp_path):
    pytest.importorskip("rclpy")
    bag = _bag(tmp_path, 400, 100.0)  # 4 s of bag at 10^4 x: due within 0.4 ms
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    p = subprocess.run([HALFCAR, "bag", "play", str(bag), "--rate", "10000"], env=env,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert f"played 400 messages from {bag}: published 400 messages in" in p.stdout
    assert "10000x requested" in p.stdout
    assert "warning: played at" in p.stderr and "the player fell behind" in p.stderr


def test_the_estimator_node_counts_every_sample_a_sender_dropped():
    pytest.importorskip("rclpy")
    sys.path.insert(0, str(Path(__file__).parent))
    from estimator_feed import run_through_estimator

    rate, n = 100.0, 600
    t = 1.0 + np.arange(n) / rate
    rng = np.random.default_rng(2)
    dropped = np.zeros(n, dtype=bool)
    dropped[rng.choice(np.arange(60, n - 1), 37, replace=False)] = True
    dropped[200:212] = True  # and a burst of 12
    keep = ~dropped
    acc = np.tile([0.0, 0.0, 9.81], (n, 1)) + rng.normal(0, 0.01, (n, 3))
    imu = ImuSeries(t[keep], acc[keep], rng.normal(0, 0.001, (n, 3))[keep])
    out = run_through_estimator(imu, {"expected_rate": rate, "filter": "kinematic"})
    d = out["diagnostics"]
    assert int(d["total_samples"]) == keep.sum()
    assert int(d["total_lost"]) == dropped.sum()  # every one, none invented
    assert float(d["first_stamp_s"]) == pytest.approx(t[0])
    assert float(d["last_stamp_s"]) == pytest.approx(t[-1])
