"""Ctrl-C (SIGINT) stops every node executable cleanly: exit status 0, no traceback.

All executables are started at once (one start-up cost on a loaded machine),
each kept idle on a topic of its own, and interrupted only when it is up: when
the graph shows the topic it publishes last in its start-up (a SIGINT before
``rclpy.init`` has installed its handler would be Python's default, which is
not what is under test). The ``halfcar`` command's ``bag play`` is interrupted
the same way while it waits for subscribers; like ``ros2 bag play`` it reports
what it played in one line and exits 0.

The list of executables is read from the packages' ``setup.py`` (as the colcon
layout test does), so a new node is covered or this test fails.
"""

from __future__ import annotations

import time

import pytest
from rosutil import TIMEOUT, Listener, NodeProcess
from test_colcon_layout import EXECUTABLES

from halfcar.io import bag_write
from halfcar.sim.imu import ImuSeries

rclpy = pytest.importorskip("rclpy")

#: executable -> (arguments and parameters that keep it idle, node name, topic it publishes
#: once it is up, expected exit status)
IDLE = {
    "simulator": ([], {"wait_for_subscribers": 1, "publish_truth": False}, "simulator",
                  "/imu", 0),
    "estimator": ([], {"input_topic": "shutdown_test/estimator_in"}, "estimator", "/pitch", 0),
    "residual_monitor": ([], {"input_topic": "shutdown_test/monitor_in",
                              "prediction_rate": 200.0}, "residual_monitor", "/residual", 0),
    "optimizer": ([], {}, "optimizer", "/optimizer/progress", 0),
    "halfcar": (["bag", "play", "{bag}", "--remap", "/imu:=/shutdown_test/play",
                 "--wait-for-subscribers", "1", "--wait-timeout", "600"], None,
                "halfcar_bag_player", "/shutdown_test/play", 0),
}


def test_every_console_script_has_an_idle_recipe():
    assert {exe for _, exe in EXECUTABLES} == set(IDLE)


@pytest.fixture(scope="module")
def interrupted(tmp_path_factory):
    """Start every executable, wait until each is up, SIGINT all; exe -> finished process."""
    import numpy as np

    n = 5
    imu = ImuSeries(np.arange(n) * 0.1, np.tile([0.0, 0.0, 9.81], (n, 1)), np.zeros((n, 3)))
    bag = bag_write.write_imu_bag(tmp_path_factory.mktemp("shutdown") / "tiny", imu)
    procs = {}
    with Listener("shutdown_listener") as ls:
        try:
            for exe, (args, params, *_rest) in IDLE.items():
                cmd = [exe] + [a.format(bag=bag) for a in args]
                procs[exe] = NodeProcess(cmd, params).start() if params is not None else \
                    _plain(cmd).start()
            for exe, (_, _, name, topic, _) in IDLE.items():
                ls.spin_until(lambda name=name, topic=topic: _publishes(ls, name, topic),
                              TIMEOUT, f"{exe} to be up ({name} publishing {topic})")
        except BaseException:
            for p in procs.values():
                p.proc.kill()
            raise
        t0 = time.monotonic()
        for p in procs.values():
            p.stop()
    assert time.monotonic() - t0 < 10 * TIMEOUT
    return procs


def _plain(cmd):
    """A NodeProcess without ``--ros-args`` (a command-line tool, not a node)."""
    p = NodeProcess(cmd)
    p.cmd = p.cmd[:len(cmd)]
    return p


def _publishes(ls, name, topic) -> bool:
    try:
        topics = ls.node.get_publisher_names_and_types_by_node(name, "/")
    except Exception:  # the node is not in the graph yet
        return False
    return any(t == topic for t, _ in topics)


@pytest.mark.parametrize("exe", list(IDLE))
def test_sigint_exits_cleanly(interrupted, exe):
    p = interrupted[exe]
    expected = IDLE[exe][-1]
    assert p.proc.returncode == expected, p.output
    assert "Traceback" not in p.stderr, p.output
    if exe == "halfcar":
        assert "interrupted after 0 messages" in p.stderr, p.output
        # Its own --remap operand is not taken by rcl as a (deprecated) remap rule.
        assert "remap rule" not in p.stderr, p.output


class _RacedExecutor:
    """An executor whose spin meets the race a Ctrl-C can cause: the context is shut down
    between two waits, and the next wait set raises rclpy's RCLError."""

    def __init__(self, shut_down: bool):
        self.shut_down = shut_down

    def add_node(self, node):
        pass

    def spin(self):
        from rclpy.impl.implementation_singleton import rclpy_implementation as impl

        if self.shut_down:
            rclpy.shutdown()
        raise impl.RCLError("failed to initialize wait set: the given context is not valid")


@pytest.mark.parametrize("shut_down", [True, False])
def test_a_shutdown_racing_the_wait_set_is_a_clean_stop_and_nothing_else_is(monkeypatch,
                                                                            shut_down):
    """The race an estimator run hit in the suite (exit 1, RCLError from a wait set after
    SIGINT) exits 0; the same error on a live context is still raised."""
    from rclpy.impl.implementation_singleton import rclpy_implementation as impl

    from halfcar_estimator import run as run_mod

    class _Node:
        def destroy_node(self):
            pass

    monkeypatch.setattr(run_mod, "_executor", lambda kind: _RacedExecutor(shut_down))
    if shut_down:
        assert run_mod.run_node("estimator", _Node, ["estimator"]) == 0
    else:
        with pytest.raises(impl.RCLError):
            run_mod.run_node("estimator", _Node, ["estimator"])
    assert not rclpy.ok()  # run_node shuts down whatever happened
