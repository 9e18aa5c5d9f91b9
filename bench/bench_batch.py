"""Fleet batch on a local Dask cluster: 1 worker against 2 (speed-up), and memory per worker.

    python bench/bench_batch.py            # 100 drives (the bundled bags, cycled)
    python bench/bench_batch.py --quick    # 10 drives

Each drive is calibrated and diagnosed (halfcar.loop.batch.process_drive) against the candidate
effects given (default: damper_asymmetry, the one a bundled bag hides; ``--candidates all``:
the whole library). The baseline is the same batch on a LocalCluster of ONE worker process,
measured in the same run; the ratio is t(1 worker) / t(2 workers), start-up and a warm-up
task per worker excluded. Peak memory per worker is the worker process's peak RSS
(getrusage) after the warm-up (one drive) and after the batch: bounded by one drive when
the second is close to the first. Checks (printed, the exit code is 1 when one fails): the
2-worker table equals the 1-worker table, and the speed-up is at least 1.8 (goal of issue
20) -- a loaded machine may miss the latter; the absolute times are noisy there.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
BAGS = ["suv_bump_10kmh", "suv_bump_10kmh_effect", "suv_bump_4p6kmh", "suv_bump_tilted_phone"]
GOAL_SPEEDUP = 1.8


def _peak_rss_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # kB on Linux


def tasks(n: int, candidates):
    from halfcar.loop.batch import DriveTask

    out = []
    for i in range(n):
        b = BAGS[i % len(BAGS)]
        out.append(DriveTask(str(ROOT / "bags" / b), str(ROOT / "bags" / f"{b}.scenario.yaml"),
                             car=f"car{i % 7}", time=1.7e9 + 86400.0 * i, name=f"{b}#{i}",
                             candidates=candidates))
    return out


def run_on(n_workers: int, work: list):
    """(seconds, table, {worker: (peak MB after warm-up, peak MB after the batch)})."""
    from distributed import Client, LocalCluster

    from halfcar.common.executor import DaskExecutor
    from halfcar.loop.batch import run_batch

    with LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                      host="127.0.0.1", dashboard_address=None) as lc, Client(lc) as client:
        ex = DaskExecutor(client=client)
        warm = work[:1] * n_workers  # imports and first-call caches, on every worker
        ex.map(_warm, warm)
        before = client.run(_peak_rss_mb)
        t0 = time.perf_counter()
        done = []
        table = run_batch(work, ex, progress=lambda d, t, r: done.append(d))
        dt = time.perf_counter() - t0
        after = client.run(_peak_rss_mb)
    return dt, table, {w: (before[w], after[w]) for w in after}


def _warm(task):
    from halfcar.loop.batch import process_drive

    return process_drive(task)["status"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="10 drives instead of 100")
    ap.add_argument("--drives", type=int, help="number of drives (overrides --quick)")
    ap.add_argument("--candidates", default="damper_asymmetry",
                    help="comma-separated effects to try, 'all' (the library) or 'none'")
    a = ap.parse_args(argv)
    n = a.drives or (10 if a.quick else 100)
    cands = (None if a.candidates == "all" else () if a.candidates == "none"
             else tuple(a.candidates.split(",")))
    work = tasks(n, cands)
    print(f"{n} drives ({', '.join(BAGS)} cycled), candidates: {a.candidates}; "
          "machine shared: absolute times are noisy, the ratio is measured in this run")
    t1, tab1, mem1 = run_on(1, work)
    print(f"baseline: 1 worker  {t1:8.1f} s  ({t1 / n:.2f} s per drive)")
    t2, tab2, mem2 = run_on(2, work)
    print(f"          2 workers {t2:8.1f} s  ({t2 / n:.2f} s per drive)")
    ratio = t1 / t2
    print(f"speed-up 2 vs 1 worker: {ratio:.2f}x (goal >= {GOAL_SPEEDUP})")
    for label, mem in (("1 worker", mem1), ("2 workers", mem2)):
        for w, (b, e) in sorted(mem.items()):
            print(f"peak RSS {label} {w}: {b:.0f} MB after one drive, {e:.0f} MB after the "
                  f"batch (+{e - b:.0f} MB)")
    drop = ["worker_s"]
    same = tab1.drop(columns=drop).equals(tab2.drop(columns=drop))
    ok_rows = int((tab2["status"] == "ok").sum())
    print(f"tables equal (1 vs 2 workers): {same}; drives ok: {ok_rows}/{n}")
    print(pd.Series(tab2["verdict"]).value_counts().to_string())
    fails = [] if same else ["the tables differ"]
    if ratio < GOAL_SPEEDUP:
        fails.append(f"speed-up {ratio:.2f} < {GOAL_SPEEDUP}")
    for f in fails:
        print(f"CHECK FAILED: {f}")
    return 1 if fails else 0


if __name__ == "__main__":
    sys.exit(main())
