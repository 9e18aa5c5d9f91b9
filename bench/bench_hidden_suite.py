"""Every hidden-effect case of tests/test_hidden_effects.py (and the phone-chain controls of
tests/test_sensor.py) through the tests' own checks.

The suite keeps two of the eleven hidden-effect cases (``SUITE_CASES``: each is a whole
diagnosis over the effect library) and one of the two 100 Hz phone controls
(``SUITE_CONTROLS``); this runs all of them with the same assertions
(``check_case``, ``check_control``) and exits 1 when one fails.

    python bench/bench_hidden_suite.py            # all 13 cases (~5-15 min)
    python bench/bench_hidden_suite.py --quick    # the cases the suite does not run
"""

import argparse
import sys
import time
import traceback
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from hidden_cases import hidden_cases  # noqa: E402
from test_hidden_effects import SUITE_CASES, check_case  # noqa: E402
from test_sensor import PHONE_CONTROLS, SUITE_CONTROLS, check_control  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true",
                    help="only the cases the test suite leaves out")
    args = ap.parse_args(argv)
    cases = [(c, check_case) for c in hidden_cases()
             if not (args.quick and c.name in SUITE_CASES)]
    cases += [(c, check_control) for c in PHONE_CONTROLS
              if not (args.quick and c.name in SUITE_CONTROLS)]
    failed = []
    for case, check in cases:
        t0 = time.perf_counter()
        try:
            check(case)
            status = "ok"
        except AssertionError:
            status = "FAILED"
            failed.append(f"{case.name} ({check.__name__})")
            traceback.print_exc()
        print(f"{case.name:22s} {check.__name__:14s} expected {case.expected:18s} {status}  "
              f"({time.perf_counter() - t0:.1f} s)", flush=True)
    print(f"{len(cases) - len(failed)}/{len(cases)} cases pass"
          + (f"; failed: {', '.join(failed)}" if failed else ""))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
