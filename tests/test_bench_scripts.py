"""The benchmarks in bench/ still run against today's library (they are not run by the suite).

Two broke silently when the library moved under them: ``bench_doe``'s per-run baseline no
longer had ``evaluate``'s signature (``executor``), and ``bench_fit``'s column-wise Jacobian
kept a finite-difference step the library had changed, so its "same fit" assertion failed.
These checks are cheap (one subprocess, one small Jacobian); ``make bench`` runs the rest.
"""

import inspect
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

BENCH = Path(__file__).resolve().parent.parent / "bench"

# In a subprocess: a bench may set environment variables (BLAS threads) when imported.
_CHECK = r"""
import contextlib, importlib, inspect, io, runpy, sys
from pathlib import Path
bench = Path(sys.argv[1])
sys.path.insert(0, str(bench))
bad = []
for p in sorted(bench.glob("bench_*.py")):
    try:
        importlib.import_module(p.stem)
    except Exception as e:  # noqa: BLE001 - every failure is reported
        bad.append(f"{p.name}: import: {type(e).__name__}: {e}")
        continue
    if "argparse" not in p.read_text():
        continue
    sys.argv = [str(p), "--help"]
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            runpy.run_path(str(p), run_name="__main__")
        bad.append(f"{p.name}: --help did not exit")
    except SystemExit as e:
        if e.code not in (0, None):
            bad.append(f"{p.name}: --help exit {e.code}")
    except Exception as e:  # noqa: BLE001
        bad.append(f"{p.name}: --help: {type(e).__name__}: {e}")
import bench_doe
from halfcar.doe.responses import evaluate
ours = list(inspect.signature(bench_doe.unbatched_evaluate).parameters)
theirs = list(inspect.signature(evaluate).parameters)
if ours != theirs:
    bad.append(f"bench_doe.unbatched_evaluate{ours} is not evaluate{theirs}")
print("BAD", bad)
"""


def test_every_bench_imports_and_its_help_runs():
    env = dict(os.environ, MPLBACKEND="Agg")
    out = subprocess.run([sys.executable, "-c", _CHECK, str(BENCH)], capture_output=True,
                         text=True, timeout=120, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "BAD []" in out.stdout, out.stdout[-2000:]


def test_bench_fit_columnwise_jacobian_is_the_library_jacobian():
    """The baseline computes the same Jacobian, column by column (the bench then asserts
    the same fit); a bound-crossing step is flipped as the library does."""
    sys.path.insert(0, str(BENCH))
    try:
        import bench_fit
    finally:
        sys.path.remove(str(BENCH))
    from halfcar.calibration.measured_drive import drive_from_imu
    from halfcar.calibration.problem import FitProblem

    imu = bench_fit.simulate_drive(bench_fit.TRUTH, bench_fit.ROAD, bench_fit.DEFAULT_SPEED,
                                   noise=bench_fit.PHONE_NOISE, seed=1, duration=4.0)
    drive = drive_from_imu(imu, bench_fit.DEFAULT_SPEED)
    prob = FitProblem([drive], bench_fit.START, bench_fit.ROAD, ("kfs", "krs", "bf", "br"))
    z = np.array([s.to_z(s.x0) for s in prob.specs])
    z[1] = prob.upper[1]  # a forward step would leave the box
    assert inspect.signature(bench_fit.columnwise_jacobian).parameters.keys() == \
        inspect.signature(FitProblem.jacobian).parameters.keys()
    J = prob.jacobian(z)
    Jc = bench_fit.columnwise_jacobian(prob, z)
    scale = np.max(np.abs(J), axis=0)
    assert np.all(scale > 0)
    assert np.max(np.abs(J - Jc) / scale) < 1e-9
