"""Bounded resources: requests sized by speed, span, levels are refused before allocating.

Rows of issue 12: ``simulate --speed 1e-9`` / ``--duration 1e7`` (MemoryError), ``--speed 0``
(ZeroDivisionError), the simulator node's run-time ``speed=1e-6`` / ``duration=1e5``,
``doe --levels 50`` (6.25 M runs), the optimizer's ``levels=60`` and its uncancellable run.
"""

import threading
import time
import tracemalloc

import pytest

from halfcar.cli import main
from halfcar.common.budget import BudgetError


@pytest.mark.parametrize("argv, msg", [
    (["--speed", "1e-9"], "memory budget"),
    (["--duration", "1e7"], "memory budget"),
    (["--speed", "0"], "--speed must be finite and > 0"),
    (["--speed", "nan"], "--speed must be finite and > 0"),
    (["--rate", "0"], "--rate must be finite and > 0"),
])
def test_simulate_refuses_before_allocating(argv, msg, capsys):
    tracemalloc.start()
    try:
        assert main(["simulate", *argv]) == 2
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    err = capsys.readouterr().err
    assert msg in err and "Traceback" not in err
    assert peak < 50e6


def test_simulate_accepts_a_speed_with_its_unit(capsys):
    assert main(["simulate", "--speed", "4.57km/h"]) == 0
    assert "1.2694 m/s" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["simulate", "--speed", "4.57furlong"])
    assert "4.57km/h" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["--speed", "1e-9"], ["--sim-duration", "1e8"],
                                  ["--speed", "0"]])
def test_record_from_sim_refuses_before_simulating(tmp_path, capsys, argv):
    out = tmp_path / "b"
    assert main(["bag", "record", "--from-sim", "-o", str(out), *argv]) == 2
    err = capsys.readouterr().err
    assert ("memory budget" in err or "must be finite and > 0" in err) and not out.exists()


@pytest.mark.parametrize("change", [{"speed": 1e-6}, {"duration": 1e5},
                                    {"solver_rate": 1e9}])
def test_simulator_node_refuses_an_oversized_drive_in_its_parameter_check(change):
    from halfcar_sim import config

    t0 = time.perf_counter()
    reason = config.check_update(config.defaults(), change)
    assert reason is not None and "memory budget" in reason
    assert time.perf_counter() - t0 < 2.0  # refused, not simulated
    assert config.check_update(config.defaults(), {"speed": 3.0}) is None


def test_doe_levels_50_is_refused_at_once_and_leaves_no_folder(tmp_path, capsys):
    out = tmp_path / "d"
    t0 = time.perf_counter()
    assert main(["doe", "--out", str(out), "--levels", "50"]) == 2
    err = capsys.readouterr().err
    assert "6,250,000 simulations" in err and "HALFCAR_MAX_RUNS" in err
    assert time.perf_counter() - t0 < 5.0
    assert not out.exists()
    assert main(["doe", "--out", str(out), "--pareto", "40"]) == 2
    assert "simulations" in capsys.readouterr().err and not out.exists()


def test_optimizer_settings_refuse_levels_60():
    from halfcar.doe.settings import config_from_settings

    with pytest.raises(BudgetError, match="12,960,000 simulations"):
        config_from_settings({"levels": 60})
    config_from_settings({"levels": 5})  # 625 runs: fine


def test_a_running_study_can_be_cancelled_from_another_thread():
    from halfcar.doe.settings import config_from_settings
    from halfcar.doe.study import Cancelled, RunControl, run_study

    cfg = config_from_settings({"levels": 7, "direct": False})  # 2401 runs: many seconds
    seen = []
    control = RunControl(lambda s, d, t: seen.append((s, d, t)))
    out = {}

    def work():
        try:
            run_study(cfg, control)
        except Cancelled as exc:
            out["cancelled"] = str(exc)

    th = threading.Thread(target=work)
    t0 = time.perf_counter()
    th.start()
    while not seen and th.is_alive():
        time.sleep(0.01)
    control.cancel()
    th.join(30)
    assert not th.is_alive() and "cancelled during simulate DOE" in out["cancelled"]
    assert seen[-1][1] < seen[-1][2] == 2401  # stopped part-way, progress was reported
    assert time.perf_counter() - t0 < 30


def test_optimizer_node_cancel_service(monkeypatch):
    rclpy = pytest.importorskip("rclpy")
    from std_srvs.srv import Trigger

    from halfcar_optimizer.optimizer_node import OptimizerNode

    rclpy.init()
    try:
        node = OptimizerNode(parameter_overrides=[
            rclpy.parameter.Parameter("levels", value=7),
            rclpy.parameter.Parameter("direct", value=False)])
        said = []
        monkeypatch.setattr(node, "_say", said.append)
        res = node._cancel(None, Trigger.Response())
        assert not res.success and "no DOE run" in res.message
        box = {}
        th = threading.Thread(target=lambda: box.update(
            r=node._run_doe(None, Trigger.Response())))
        th.start()
        while not any("%" in s for s in said) and th.is_alive():
            time.sleep(0.01)
        res = node._cancel(None, Trigger.Response())
        assert res.success and "cancelling" in res.message
        th.join(30)
        assert not th.is_alive()
        assert not box["r"].success and "cancelled" in box["r"].message
        assert any("simulate DOE" in s and "%" in s for s in said)
        node.destroy_node()
    finally:
        rclpy.shutdown()
