"""Reusable helpers for tests that talk DDS: start a node process, receive, wait.

Every helper uses its own :class:`rclpy.context.Context`, so tests in one
process never share ROS state, and every process started here gets the
test's environment (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and the
per-worker ``ROS_DOMAIN_ID`` set by ``conftest.py``). Waits poll DDS state
with generous timeouts; nothing sleeps for synchronisation.

Typical use::

    with Listener() as ls:
        imu = ls.subscribe("imu", Imu)
        with NodeProcess(["simulator"], {"rate_factor": 0.0, "wait_for_subscribers": 1,
                                        "publish_truth": False}):
            ls.spin_until(lambda: len(imu) >= 10, timeout=30)
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

#: Generous default for anything that waits on DDS on a loaded 2-core machine (s).
TIMEOUT = 30.0

BIN = Path(sys.executable).parent


def ros_env(extra: Mapping[str, str] | None = None) -> dict[str, str]:
    """The environment for a child process that starts DDS: localhost only, our domain."""
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("ROS_DOMAIN_ID", os.environ.get("ROS_DOMAIN_ID", "0"))
    env["PYTHONUNBUFFERED"] = "1"
    if extra:
        env.update(extra)
    return env


def format_value(value) -> str:
    """A Python value as a ``-p name:=value`` literal (YAML, as rcl parses it)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)  # keeps the decimal point: "2.0" stays a double
    return str(value)


def ros_args(params: Mapping[str, object] | None = None,
             params_file: str | os.PathLike | None = None) -> list[str]:
    """``--ros-args [--params-file f] -p a:=1 ...`` for a node command line."""
    out = ["--ros-args"]
    if params_file is not None:
        out += ["--params-file", str(params_file)]
    for name, value in (params or {}).items():
        out += ["-p", f"{name}:={format_value(value)}"]
    return out


class NodeProcess:
    """A node run as a child process; a context manager that stops it with SIGINT.

    Parameters
    ----------
    cmd : the executable and its own arguments; a bare name is looked up next
        to the test interpreter (the venv's console scripts).
    params, params_file : ROS parameters passed with ``--ros-args``.
    env : extra environment variables.
    """

    def __init__(self, cmd: Sequence[str], params: Mapping[str, object] | None = None,
                 params_file=None, env: Mapping[str, str] | None = None):
        cmd = list(cmd)
        if os.sep not in cmd[0] and (BIN / cmd[0]).exists():
            cmd[0] = str(BIN / cmd[0])
        self.cmd = cmd + ros_args(params, params_file)
        self.env = ros_env(env)
        self.proc: subprocess.Popen | None = None
        self.stdout = ""
        self.stderr = ""

    def start(self) -> NodeProcess:
        self.proc = subprocess.Popen(self.cmd, env=self.env, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
        return self

    def wait(self, timeout: float = TIMEOUT) -> int:
        """Wait for the process to exit by itself; returns its exit code."""
        out, err = self.proc.communicate(timeout=timeout)
        self.stdout += out
        self.stderr += err
        return self.proc.returncode

    def stop(self, timeout: float = TIMEOUT) -> int:
        """Ctrl-C (SIGINT), then wait; kills after ``timeout``. Returns the exit code."""
        if self.proc is None:
            return 0
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            return self.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.wait(timeout)
            raise

    def __enter__(self) -> NodeProcess:
        return self.start()

    def __exit__(self, *exc):
        if self.proc is not None and self.proc.returncode is None:
            self.stop()

    @property
    def output(self) -> str:
        return f"--- stdout\n{self.stdout}\n--- stderr\n{self.stderr}"


class Listener:
    """A test-side node in its own context that collects messages.

    ``subscribe`` returns a list that fills as messages arrive while one of
    the ``spin_*`` methods runs. QoS defaults to reliable, keep-last 1000.
    """

    def __init__(self, name: str = "test_listener"):
        self.name = name

    def __enter__(self) -> Listener:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(self.name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        return self

    def __exit__(self, *exc):
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()

    def qos(self, depth: int = 1000, reliable: bool = True):
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE if reliable
                          else ReliabilityPolicy.BEST_EFFORT)

    def subscribe(self, topic: str, msg_type, qos=None) -> list:
        """Collect every message on ``topic`` into the returned list."""
        got: list = []
        self.node.create_subscription(msg_type, topic, got.append, qos or self.qos())
        return got

    def spin_until(self, predicate: Callable[[], bool], timeout: float = TIMEOUT,
                   what: str = "condition") -> None:
        """Spin until ``predicate()`` holds; AssertionError after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
            self.executor.spin_once(timeout_sec=0.05)

    def spin_for_count(self, got: list, n: int, timeout: float = TIMEOUT) -> list:
        """Spin until ``got`` holds at least ``n`` messages; returns ``got``."""
        self.spin_until(lambda: len(got) >= n, timeout, f"{n} messages (have {len(got)})")
        return got

    def wait_for_publishers(self, topic: str, n: int = 1, timeout: float = TIMEOUT) -> None:
        """Wait until ``topic`` has ``n`` publishers (discovery, not message flow)."""
        self.spin_until(lambda: self.node.count_publishers(topic) >= n, timeout,
                        f"{n} publisher(s) on {topic}")

    def wait_future(self, future, timeout: float = TIMEOUT):
        """Spin until an rclpy future is done; returns its result."""
        self.spin_until(future.done, timeout, "a service response")
        return future.result()


def stamp_seconds(msg) -> float:
    """``header.stamp`` of a message in seconds."""
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def stamp_ns(msg) -> int:
    """``header.stamp`` of a message in integer nanoseconds."""
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


#: Python source that prints ``proto local_address`` (hex, as /proc/net gives it) of every
#: socket this process holds: appended to a probe that has started DDS (needs ``import os``).
LIST_SOCKETS = """
inodes = set()
for fd in os.listdir("/proc/self/fd"):
    try:
        link = os.readlink(f"/proc/self/fd/{fd}")
    except OSError:
        continue
    if link.startswith("socket:["):
        inodes.add(link[8:-1])
for proto in ("udp", "tcp", "udp6", "tcp6"):
    with open(f"/proc/net/{proto}") as f:
        next(f)
        for line in f:
            p = line.split()
            if p[9] in inodes:
                print(proto, p[1])
"""
