"""The optimiser node over DDS: ~/run_doe answers with the recommended coefficients,
publishes them latched, sets them as parameters and keeps serving during a run."""

import math
import os
import subprocess
import sys
import time

import pytest
import yaml

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from rcl_interfaces.msg import Parameter as ParamMsg  # noqa: E402
from rcl_interfaces.msg import ParameterType, ParameterValue  # noqa: E402
from rcl_interfaces.srv import GetParameters, SetParameters  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from std_msgs.msg import Float64MultiArray, String  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from halfcar.doe.settings import config_from_settings  # noqa: E402
from halfcar.doe.study import run_study  # noqa: E402

SETTINGS = {"factors": ["kfs", "krs", "bf", "br"], "levels": 3, "speeds_kmh": [8.0],
            "rate": 500.0, "direct": True}
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
TIMEOUT = 120.0


def _wait(executor, pred, timeout=TIMEOUT, what="condition"):
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        executor.spin_once(timeout_sec=0.1)


@pytest.fixture
def node_process(tmp_path):
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump({"optimizer": {"ros__parameters": SETTINGS}}))
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "halfcar_optimizer.optimizer_node",
                             "--ros-args", "--params-file", str(params)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    yield proc
    proc.send_signal(2)  # SIGINT: the node shuts down cleanly
    try:
        proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _param(name, ptype, **value):
    return ParamMsg(name=name, value=ParameterValue(type=ptype, **value))


def test_run_doe_over_dds(node_process):
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        node = rclpy.create_node("doe_test_client", context=ctx)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        run = node.create_client(Trigger, "/optimizer/run_doe")
        getp = node.create_client(GetParameters, "/optimizer/get_parameters")
        setp = node.create_client(SetParameters, "/optimizer/set_parameters")
        recs, arrays, progress = [], [], []
        node.create_subscription(DiagnosticStatus, "/optimizer/recommended", recs.append, LATCHED)
        node.create_subscription(Float64MultiArray, "/optimizer/recommended_array",
                                 arrays.append, LATCHED)
        node.create_subscription(String, "/optimizer/progress", progress.append,
                                 QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
        for c in (run, getp, setp):
            assert c.wait_for_service(timeout_sec=TIMEOUT), f"{c.srv_name} not available"
        pub_ok = lambda: node.count_publishers("/optimizer/progress") > 0  # noqa: E731
        _wait(ex, pub_ok, what="progress publisher")

        # Validation: a bad setting and an attempt to write an output are refused.
        fut = setp.call_async(SetParameters.Request(parameters=[
            _param("levels", ParameterType.PARAMETER_INTEGER, integer_value=1),
            ]))
        _wait(ex, fut.done, what="set_parameters")
        res = fut.result().results[0]
        assert not res.successful and "levels" in res.reason
        fut = setp.call_async(SetParameters.Request(parameters=[
            _param("recommended.kfs", ParameterType.PARAMETER_DOUBLE, double_value=1.0)]))
        _wait(ex, fut.done, what="set_parameters")
        assert not fut.result().results[0].successful

        first = run.call_async(Trigger.Request())
        _wait(ex, lambda: any("simulate DOE" in m.data for m in progress), what="run started")
        # While the run is going, the node still answers parameter requests and
        # refuses a second run at once.
        gp = getp.call_async(GetParameters.Request(names=["levels"]))
        second = run.call_async(Trigger.Request())
        _wait(ex, lambda: gp.done() and second.done(), what="concurrent answers")
        assert not first.done()  # both answered while the run was still going
        assert gp.result().values[0].integer_value == 3
        assert not second.result().success and "in progress" in second.result().message
        _wait(ex, first.done, what="run_doe")
        reply = first.result()
        assert reply.success, reply.message
        assert "surrogate optimum" in reply.message

        _wait(ex, lambda: recs and arrays, what="latched recommendation")
        got = {kv.key: float(kv.value) for kv in recs[-1].values}
        names = arrays[-1].layout.dim[0].label.split(",")
        assert names == SETTINGS["factors"]
        # The same study in this process gives the same recommendation.
        ref = run_study(config_from_settings({**SETTINGS, "direct": False})).recommended
        for i, n in enumerate(names):
            assert got[n] == pytest.approx(ref[n], rel=1e-6)
            assert arrays[-1].data[i] == pytest.approx(ref[n], rel=1e-6)
            assert 0.8 * {"kfs": 1e5, "krs": 2e5, "bf": 5e3, "br": 5e3}[n] - 1e-6 <= got[n]
        assert 0 < got["D"] <= 1

        fut = getp.call_async(GetParameters.Request(names=[f"recommended.{n}" for n in names]
                                                    + ["recommended.m3"]))
        _wait(ex, fut.done, what="get_parameters")
        vals = [v.double_value for v in fut.result().values]
        for n, v in zip(names, vals, strict=False):
            assert v == pytest.approx(got[n], rel=1e-12)
        assert math.isnan(vals[-1])  # not a factor: never recommended
        # A late subscriber still receives the latched recommendation.
        late = []
        node.create_subscription(DiagnosticStatus, "/optimizer/recommended", late.append, LATCHED)
        _wait(ex, lambda: late, what="late latched message")
        assert {kv.key: kv.value for kv in late[0].values} == {kv.key: kv.value
                                                                for kv in recs[-1].values}
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def test_bad_launch_parameter_is_a_clean_error():
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    proc = subprocess.run([sys.executable, "-m", "halfcar_optimizer.optimizer_node",
                           "--ros-args", "-p", "model:=cubic"], env=env, capture_output=True,
                          text=True, timeout=TIMEOUT)
    assert proc.returncode == 2
    assert "model must be one of" in proc.stderr and "cubic" in proc.stderr
    assert "Traceback" not in proc.stderr
