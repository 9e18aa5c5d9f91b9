"""Whole-process start-up of the ``halfcar`` command, against baselines measured in the same run.

Each command runs as a fresh process (what a user waits for), several times in turn with the
baselines ``python -c pass``, ``python -c "import numpy"`` and ``python -c "import
scipy.signal"``; the table gives the median wall
and CPU (user + sys of the child) seconds and the ratio of the median wall to each baseline.
Goals (issue 20, on an idle 2-core machine): ``halfcar --help`` <= 0.2 s, ``halfcar doe
--paper-example`` <= 3 s. On a loaded machine read the CPU column and the ratios.

    python bench/bench_startup.py            # 5 runs each
    python bench/bench_startup.py --quick    # 2 runs each
"""

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _halfcar() -> str:
    here = Path(sys.executable).with_name("halfcar")
    return str(here) if here.exists() else "halfcar"


def commands(out: Path) -> dict[str, list[str]]:
    """Name -> argv: the three baselines first, then the ``halfcar`` commands timed."""
    hc = _halfcar()
    return {
        "python -c pass": [sys.executable, "-c", "pass"],
        "python -c 'import numpy'": [sys.executable, "-c", "import numpy"],
        # what every command that simulates a phone pays (scipy 1.17 parses ~800 docstrings
        # at this import for its array-API notes, and loads scipy.stats and spatial with it)
        "python -c 'import scipy.signal'": [sys.executable, "-c", "import scipy.signal"],
        "halfcar --help": [hc, "--help"],
        "halfcar doe --help": [hc, "doe", "--help"],
        "halfcar doe --paper-example --no-plots": [hc, "doe", "--paper-example", "--no-plots",
                                                    "--out", str(out / "np"), "--force"],
        "halfcar doe --paper-example": [hc, "doe", "--paper-example", "--out", str(out / "p"),
                                        "--force"],
    }


def run_once(argv: list[str], env: dict) -> tuple[float, float]:
    """Wall and CPU (user + sys) seconds of one run of ``argv`` (output discarded)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(argv)}: rc {p.returncode}\n{p.stderr.decode()[-2000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="2 runs of each command")
    ap.add_argument("--runs", type=int, default=None, help="runs of each command (default 5)")
    args = ap.parse_args(argv)
    runs = args.runs or (2 if args.quick else 5)
    env = dict(os.environ, MPLBACKEND="Agg", ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    with tempfile.TemporaryDirectory() as tmp:
        cmds = commands(Path(tmp))
        for argv_ in cmds.values():  # warm-up: file caches, numba's on-disk cache
            run_once(argv_, env)
        times = {name: [] for name in cmds}
        for _ in range(runs):  # interleaved, so a change in the machine's load hits all alike
            for name, argv_ in cmds.items():
                times[name].append(run_once(argv_, env))
    wall = {n: statistics.median(w for w, _ in t) for n, t in times.items()}
    cpu = {n: statistics.median(c for _, c in t) for n, t in times.items()}
    base, npy = "python -c pass", "python -c 'import numpy'"
    print(f"{runs} runs each, medians (one process each; wall is noisy on a shared machine)")
    print(f"{'command':42s} {'wall s':>7s} {'cpu s':>7s} {'/pass':>7s} {'/numpy':>7s}")
    for n in cmds:
        print(f"{n:42s} {wall[n]:7.3f} {cpu[n]:7.3f} {wall[n] / wall[base]:7.1f} "
              f"{wall[n] / wall[npy]:7.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
