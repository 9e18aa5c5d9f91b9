"""Scale-out (halfcar.common.executor, halfcar.loop.batch, `halfcar batch`,
`doe --scheduler`): a Dask LocalCluster of 2 worker processes gives exactly the serial
numbers; the fleet table carries the physics of each drive; the fleet summary finds drift
and outliers.

One cluster serves the whole module (its start-up is the expensive part); it listens on
loopback only.
"""

import json
import math
import os

import numpy as np
import pandas as pd
import pytest

from halfcar.cli import main
from halfcar.common.executor import DaskExecutor, SerialExecutor, make_executor
from halfcar.doe.design import FactorSpace, make_design
from halfcar.doe.responses import Manoeuvre, evaluate
from halfcar.doe.study import DoeConfig, run_study
from halfcar.loop.batch import DriveTask, fleet_summary, read_manifest, run_batch
from halfcar.vehicle.params import VehicleParams

distributed = pytest.importorskip("distributed")

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BAGS = os.path.join(ROOT, "bags")
#: A clean drive calibrated only, and the drive with a hidden damper asymmetry tried
#: against that one effect: the two cheapest tasks that still hold a verdict each.
FLEET = [DriveTask(f"{BAGS}/suv_bump_10kmh", f"{BAGS}/suv_bump_10kmh.scenario.yaml",
                   car="A", candidates=()),
         DriveTask(f"{BAGS}/suv_bump_10kmh_effect",
                   f"{BAGS}/suv_bump_10kmh_effect.scenario.yaml", car="B",
                   candidates=("damper_asymmetry",))]
#: Columns that measure the run, not the drive.
RUN_COLUMNS = ["worker_s"]


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as lc, \
            distributed.Client(lc) as client:
        yield DaskExecutor(client=client)


@pytest.fixture(scope="module")
def serial_table():
    return run_batch(FLEET)


def _square(x):
    return x * x, os.getpid()


def _fails(x):
    raise ValueError(f"task {x} fails")


# -- the executor -------------------------------------------------------------------------
def test_dask_map_keeps_the_task_order_and_runs_on_two_processes(cluster):
    seen = []
    out = cluster.map(_square, list(range(12)), progress=lambda d, t: seen.append((d, t)))
    assert [v for v, _ in out] == [i * i for i in range(12)]
    pids = {p for _, p in out}
    assert os.getpid() not in pids and 1 <= len(pids) <= 2
    assert seen == [(d, 12) for d in range(1, 13)]
    assert cluster.n_workers == 2
    assert SerialExecutor().map(_square, [3])[0][0] == 9


def test_a_failing_task_raises_its_error(cluster):
    with pytest.raises(ValueError, match="task [12] fails"):
        cluster.map(_fails, [1, 2])


def test_executor_choice_is_checked_in_one_line():
    assert isinstance(make_executor(), SerialExecutor)
    with pytest.raises(ValueError, match="--scheduler or --workers, not both"):
        make_executor("tcp://127.0.0.1:1", 2)
    with pytest.raises(ValueError, match="--workers must be >= 1; got 0"):
        make_executor(workers=0)
    with pytest.raises(ValueError, match=r"--scheduler tcp://127\.0\.0\.1:1: no Dask scheduler"):
        DaskExecutor("tcp://127.0.0.1:1", timeout=1.0)


# -- the DOE ------------------------------------------------------------------------------
def test_doe_on_the_cluster_gives_the_serial_numbers(cluster):
    design = make_design(4, "full", levels=3)
    space = FactorSpace.around(VehicleParams(), ["kfs", "krs", "bf", "br"], 20.0)
    scen = [Manoeuvre(speed=1.27), Manoeuvre(speed=4.0)]
    done = []
    ser = evaluate(space.vehicles(design), scen, rate=500.0, chunk=16).values
    par = evaluate(space.vehicles(design), scen, rate=500.0, chunk=16, executor=cluster,
                   progress=lambda d, t: done.append(d)).values
    assert np.array_equal(ser, par)  # bit for bit: the same chunks, the same arithmetic
    assert sorted(done) == done and done[-1] == 81 * 2 and len(done) == 2 * 6
    cfg = DoeConfig(scenarios=[Manoeuvre(speed=1.27)], direct=False)
    a, b = run_study(cfg), run_study(cfg, executor=cluster)
    assert np.array_equal(a.table, b.table)
    assert np.array_equal(a.surrogate.coded, b.surrogate.coded)
    assert a.surrogate.D == b.surrogate.D


def test_doe_cli_on_a_scheduler_writes_the_serial_report(cluster, tmp_path, capsys):
    args = ["doe", "--factors", "kfs,bf", "--no-direct", "--no-plots", "--speeds-kmh", "6"]
    assert main([*args, "--out", str(tmp_path / "serial")]) == 0
    assert main([*args, "--out", str(tmp_path / "dask"), "--scheduler", cluster.address]) == 0
    a = json.loads((tmp_path / "serial" / "report.json").read_text())
    b = json.loads((tmp_path / "dask" / "report.json").read_text())
    a.pop("timings_s"), b.pop("timings_s")
    assert a == b
    assert len(a["surrogate_optimum"]["coded"]) == 2  # a real optimum was compared


# -- the fleet ----------------------------------------------------------------------------
def _same(a: pd.DataFrame, b: pd.DataFrame):
    a, b = a.drop(columns=RUN_COLUMNS), b.drop(columns=RUN_COLUMNS)
    assert list(a.columns) == list(b.columns)
    pd.testing.assert_frame_equal(a, b, check_exact=True)


def test_batch_on_the_cluster_gives_the_serial_table(cluster, serial_table):
    rows = []
    table = run_batch(FLEET, cluster, progress=lambda d, t, r: rows.append((d, t, r["drive"])))
    _same(serial_table, table)
    assert sorted(d for d, _, _ in rows) == [1, 2] and {n for *_, n in rows} == {
        "suv_bump_10kmh", "suv_bump_10kmh_effect"}


def test_batch_table_carries_each_drive_s_physics(serial_table):
    clean, effect = (serial_table.iloc[i] for i in range(2))
    assert list(serial_table["status"]) == ["ok", "ok"]
    # The clean drive is the Table 3 SUV: its calibration holds the truth within its errors,
    # its residual is the sensor noise, and no effect was asked for.
    truth = VehicleParams()
    for p in ("kfs", "krs", "bf", "br"):
        assert abs(clean[p] - getattr(truth, p)) < 4 * clean[f"{p}_se"], p
    assert clean["verdict"] == "none" and clean["noise_consistent"]
    assert 0.8 < clean["reduced_chi2"] < 1.25
    # The other hides a damper asymmetry of 0.4 (bags/suv_bump_10kmh_effect.json): named,
    # strongly, with its magnitude within its standard error band.
    hidden = json.loads(open(f"{BAGS}/suv_bump_10kmh_effect.json").read())["hidden_effects"][0]
    assert effect["verdict"] == hidden["name"] and effect["delta_bic"] < -10
    a, se = effect["damper_asymmetry.asymmetry"], effect["damper_asymmetry.asymmetry_se"]
    assert abs(a - hidden["asymmetry"]) < 4 * se and se < 0.1
    assert math.isnan(clean["damper_asymmetry.asymmetry"])
    assert clean["fit_percent.accel_z"] > 90


def test_batch_cli_writes_the_parquet_table_and_summary(cluster, serial_table, tmp_path,
                                                        capsys):
    man = tmp_path / "fleet.yaml"
    man.write_text(
        f"scenario: {BAGS}/suv_bump_10kmh.scenario.yaml\n"
        "drives:\n"
        f"  - {{bag: {BAGS}/suv_bump_10kmh, car: A}}\n"
        f"  - {{bag: {BAGS}/missing_bag, car: A, date: 2026-03-01}}\n")
    out = tmp_path / "fleet.parquet"
    rc = main(["batch", "--manifest", str(man), "--candidates", "none", "--out", str(out),
               "--scheduler", cluster.address])
    text = capsys.readouterr().out
    assert rc == 1  # a drive failed: said, kept in the table, and the others done
    table = pd.read_parquet(out)
    assert list(table["status"]) == ["ok", "error"]
    assert "bag not found" in table.loc[1, "error"] and table.loc[1, "time"] == pytest.approx(
        1772323200.0)
    _same(serial_table.iloc[[0]].reset_index(drop=True).dropna(axis=1, how="all"),
          table.iloc[[0]].dropna(axis=1, how="all"))
    assert "1 of 2 drives calibrated" in text and "failed: missing_bag" in text
    assert "[batch] 2/2 (100 %)" in text
    assert out.with_suffix(".summary.md").read_text().startswith("# Fleet summary")


def test_batch_cli_refuses_bad_input_in_one_line(tmp_path, capsys):
    bad = tmp_path / "fleet.csv"
    bad.write_text("bag,car,colour\nx,A,red\n")
    cases = [(["batch", f"{BAGS}/suv_bump_10kmh"], "BAGs need --scenario"),
             (["batch", "--manifest", str(bad)], "unknown field(s) ['colour']"),
             (["batch", "--manifest", str(tmp_path / "none.yaml")], "manifest not found"),
             (["batch", f"{BAGS}/suv_bump_10kmh", "--scenario",
               f"{BAGS}/suv_bump_10kmh.scenario.yaml", "--candidates", "nope"],
              "unknown effect(s) ['nope']"),
             (["batch", f"{BAGS}/suv_bump_10kmh", "--scenario",
               f"{BAGS}/suv_bump_10kmh.scenario.yaml", "--out", str(tmp_path / "t.csv")],
              "give a .parquet file")]
    for argv, msg in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert msg in err and len(err.splitlines()) == 1, err


def test_manifest_paths_are_relative_to_it_and_dates_are_utc(tmp_path):
    (tmp_path / "sub").mkdir()
    csv = tmp_path / "sub" / "fleet.csv"
    csv.write_text("bag,car,date,scenario\nd1,A,2026-01-02,s.yaml\nd2,B,2026-01-02T12:00:00"
                   "+02:00,\n")
    tasks = read_manifest(csv, scenario=tmp_path / "default.yaml", candidates=())
    assert [t.bag for t in tasks] == [str(tmp_path / "sub" / "d1"), str(tmp_path / "sub" / "d2")]
    assert tasks[0].scenario == str(tmp_path / "sub" / "s.yaml")
    assert tasks[1].scenario == str(tmp_path / "default.yaml")
    assert tasks[0].time == 1767312000.0 and tasks[1].time == 1767312000.0 + 10 * 3600
    assert tasks[0].candidates == () and tasks[1].car == "B"
    with pytest.raises(ValueError, match="drive 0: date: not an ISO 8601"):
        csv.write_text("bag,date\nd1,yesterday\n")
        read_manifest(csv, scenario=tmp_path / "s.yaml")
    with pytest.raises(ValueError, match="drive 0: no scenario"):
        csv.write_text("bag\nd1\n")
        read_manifest(csv)


def test_fleet_summary_finds_the_drifting_car_and_the_outlier():
    rng = np.random.default_rng(5)
    truth = VehicleParams()
    rows = []
    for car, slope in (("A", -0.004), ("B", 0.0)):  # A's front damper loses 0.4 %/day
        for k, day in enumerate(np.linspace(0, 60, 12)):
            rows.append({"drive": f"{car}{k}", "car": car, "status": "ok", "verdict": "none",
                         "time": 1.7e9 + day * 86400, "fit_percent_mean": 90 + rng.normal(),
                         "kfs": truth.kfs * (1 + 0.005 * rng.normal()),
                         "bf": truth.bf * (1 + slope * day + 0.005 * rng.normal())})
    rows[17]["kfs"] = truth.kfs * 1.3  # one drive of B far from the fleet
    table = pd.DataFrame(rows)
    before = table.copy()
    s = fleet_summary(table)
    pd.testing.assert_frame_equal(table, before)  # the caller's table is not altered
    drifting = s.trends[s.trends["drifting"]]
    assert list(zip(drifting["car"], drifting["parameter"], strict=True)) == [("A", "bf")]
    assert drifting["change_pct"].iloc[0] == pytest.approx(-100 * 0.004 * 60, rel=0.15)
    assert list(zip(s.outliers["drive"], s.outliers["column"], strict=True)) == [("B5", "kfs")]
    assert any(line.startswith("drifting: A bf") for line in s.lines)
    few = fleet_summary(table.iloc[:2])
    assert any("outliers: not looked for" in line for line in few.lines)
    assert any("drift: not looked for" in line for line in few.lines)


def test_optimizer_node_submits_to_the_scheduler_with_the_serial_numbers(cluster):
    rclpy = pytest.importorskip("rclpy")
    from rclpy.parameter import Parameter
    from std_srvs.srv import Trigger

    from halfcar.doe.settings import config_from_settings
    from halfcar_optimizer.optimizer_node import OptimizerNode

    settings = {"factors": ["kfs", "bf"], "levels": 3, "speeds_kmh": [6.0], "direct": False}
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        node = OptimizerNode(context=ctx, parameter_overrides=[
            Parameter("scheduler", value=cluster.address),
            *(Parameter(k, value=v) for k, v in settings.items())])
        said = []
        node._say = said.append  # the progress lines, without a subscriber
        res = node._run_doe(Trigger.Request(), Trigger.Response())
        assert res.success, res.message
        assert any(cluster.address in s for s in said)
        serial = run_study(config_from_settings(settings))
        assert np.array_equal(node.last_result.table, serial.table)
        assert np.array_equal(node.last_result.surrogate.coded, serial.surrogate.coded)
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
