"""Benchmark: the optimiser end to end and a large DOE.

1. 81-run DOE (3^4 full factorial on kfs, krs, bf, br, the paper's bump at
   4.57 km/h, 500 Hz) + quadratic regression of 7 responses + desirability
   optimisation + confirmation run (target <= 1 s). Baseline in the same run:
   the same study with every DOE run simulated by its own ``simulate`` call
   (no batching).
2. 729-run DOE (3^6 full factorial on kfs, krs, bf, br, kft, krt): responses
   only (target <= 3 s, peak memory <= 500 MB), in chunks of 128; baseline in
   the same run: one unchunked batch (all trajectories in memory at once).
   Peak memory is tracemalloc's peak of Python/numpy allocations during the call.

``--quick`` (``make bench``): part 1 only, one repetition.

OpenBLAS threads default to 1 here (export OPENBLAS_NUM_THREADS to override):
the DOE's linear algebra is many small matrices, and on a shared 2-core machine
BLAS worker threads only oversubscribe the cores (measured 3-10x slower wall
time with the default thread count). Times are best-of-N wall clock; CPU time
is printed beside them because the machine is shared.
"""

import argparse
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import time  # noqa: E402
import tracemalloc

import numpy as np  # noqa: E402

from halfcar.doe import responses as resp_mod  # noqa: E402
from halfcar.doe.design import FactorSpace, full_factorial  # noqa: E402
from halfcar.doe.responses import RESPONSES, ResponseTable, evaluate  # noqa: E402
from halfcar.doe.study import DoeConfig, run_study  # noqa: E402

CPU = {}


def timed(fn, repeat=3):
    """Best wall time of ``repeat`` calls; the CPU time of that call goes in CPU[fn]."""
    best, out = np.inf, None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        dt = time.perf_counter() - t0
        if dt < best:
            best, CPU["last"] = dt, time.process_time() - c0
    return best, out


def peak_mb(fn):
    tracemalloc.start()
    tracemalloc.reset_peak()
    try:
        out = fn()
        return tracemalloc.get_traced_memory()[1] / 2 ** 20, out
    finally:
        tracemalloc.stop()


def unbatched_evaluate(params, scenarios=None, names=tuple(RESPONSES), *, rate=500.0,
                       chunk=128, progress=None, executor=None):
    """Baseline: one simulate call per vehicle, in this process (``evaluate``'s signature:
    tests/test_bench_scripts.py holds the two equal, so the swap cannot drift again)."""
    n = params.batch_size or 1
    rows = [resp_mod.evaluate(params.unbatch(i), scenarios, names, rate=rate).values
            for i in range(n)]
    return ResponseTable(np.concatenate(rows, 0), list(scenarios or [resp_mod.Manoeuvre()]),
                         list(names))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the 81-run study only, once")
    args = ap.parse_args(argv)
    cfg = DoeConfig(direct=False)
    run_study(cfg)  # warm-up (imports, caches)
    t_study, res = timed(lambda: run_study(cfg), repeat=1 if args.quick else 5)
    import halfcar.doe.study as study_mod

    orig = study_mod.evaluate
    study_mod.evaluate = unbatched_evaluate
    try:
        t_loop, res_loop = timed(lambda: run_study(cfg), repeat=1)
    finally:
        study_mod.evaluate = orig
    assert np.allclose(res.surrogate.coded, res_loop.surrogate.coded, atol=1e-6)
    parts = ", ".join(f"{k} {v * 1e3:.0f} ms" for k, v in res.timings.items())
    cpu_study = CPU["last"]
    print(f"OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']}")
    print(f"81-run study, batched:        {t_study:.3f} s wall, {cpu_study:.3f} s CPU ({parts})")
    print(f"81-run study, per-run loop:   {t_loop:.3f} s  -> batched is "
          f"{t_loop / t_study:.1f}x faster")
    verdict = "OK" if t_study <= 1.0 else "OVER"
    print(f"  target <= 1 s: {verdict}")
    if args.quick:
        return

    six = ["kfs", "krs", "bf", "br", "kft", "krt"]
    space = FactorSpace.around(None, six, 20)
    d = full_factorial(6, 3)
    vp = space.vehicles(d)
    evaluate(space.vehicles(d[:8]))  # warm-up
    rows = []
    for chunk in (64, 128, 256, 729):
        t, _ = timed(lambda c=chunk: evaluate(vp, chunk=c), repeat=2)
        cpu = CPU["last"]
        mem, tab = peak_mb(lambda c=chunk: evaluate(vp, chunk=c))
        rows.append((chunk, t, mem))
        print(f"729-run DOE, chunk {chunk:3d}:      {t:.3f} s wall, {cpu:.3f} s CPU, "
              f"peak {mem:6.1f} MB")
    base = rows[-1]
    for chunk, t, mem in rows[:-1]:
        print(f"  chunk {chunk} vs unchunked baseline: {base[1] / t:.2f}x time, "
              f"{base[2] / mem:.1f}x less memory")
    c128 = [r for r in rows if r[0] == 128][0]
    ok = "OK" if c128[1] <= 3.0 and c128[2] <= 500 else "OVER"
    print(f"  target (chunk 128) <= 3 s and <= 500 MB: {ok}")
    t729, res729 = timed(lambda: run_study(DoeConfig(factors=six, direct=False)), repeat=1)
    print(f"729-run study (28-term quadratic, optimiser, confirmation): {t729:.3f} s wall, "
          f"{CPU['last']:.3f} s CPU")
    import resource

    print(f"max RSS of the benchmark process: "
          f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")


if __name__ == "__main__":
    main()
