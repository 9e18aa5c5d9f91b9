"""Every hidden-effect case of tests/test_hidden_effects.py (and the phone-chain controls of
tests/test_sensor.py, the plug-in drives of tests/test_plugin_drive.py, the independent drives
of tests/test_independent_diagnose.py, the ``halfcar fit`` unknown-road case of
tests/test_roadfit.py) through the tests' own checks.

The suite keeps two of the eleven hidden-effect cases (``SUITE_CASES``: each is a whole
diagnosis over the effect library), one of the two 100 Hz phone controls (``SUITE_CONTROLS``)
one of the two plug-in drives (``SUITE_RATES``: each a whole ``halfcar lab`` loop) and two of
the three independent drives (``SUITE_KEYS``) and one of the two phone chains of the unknown-road
``fit`` case (``SUITE_CLI_CHAINS``: the unknown chain fits the cutoff with every road family);
this runs all of them with the same assertions (``check_case``, ``check_control``,
``check_plugin_case``, ``check_indep_case``, ``check_fit_cli_unknown_road``) and exits 1 when
one fails.

    python bench/bench_hidden_suite.py            # all 18 cases (~7-20 min)
    python bench/bench_hidden_suite.py --quick    # the cases the suite does not run
"""

import argparse
import sys
import tempfile
import time
import traceback
from pathlib import Path
from types import SimpleNamespace

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from hidden_cases import hidden_cases  # noqa: E402
from test_hidden_effects import SUITE_CASES, check_case  # noqa: E402
from test_independent_diagnose import CASES as INDEP_CASES  # noqa: E402
from test_independent_diagnose import SUITE_KEYS, check_indep_case  # noqa: E402
from test_plugin_drive import PLUGIN_CHAINS, SUITE_RATES, check_plugin_case  # noqa: E402
from test_roadfit import (  # noqa: E402
    CLI_BUMP,
    CLI_CHAINS,
    SUITE_CLI_CHAINS,
    check_fit_cli_unknown_road,
    write_drive_bag,
)
from test_sensor import PHONE_CONTROLS, SUITE_CONTROLS, check_control  # noqa: E402


def check_plugin(case) -> None:
    """:func:`check_plugin_case` in a fresh temporary folder."""
    with tempfile.TemporaryDirectory() as tmp:
        check_plugin_case(case.rate, Path(tmp))


def check_indep(case) -> None:
    """:func:`check_indep_case` in a fresh temporary folder."""
    with tempfile.TemporaryDirectory() as tmp:
        check_indep_case(case.key, Path(tmp))


def check_roadfit(case) -> None:
    """:func:`check_fit_cli_unknown_road` on a fresh bump drive in a temporary folder."""
    with tempfile.TemporaryDirectory() as tmp:
        bag = write_drive_bag(Path(tmp) / "bag", CLI_BUMP)
        check_fit_cli_unknown_road(case.chain, bag, Path(tmp))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true",
                    help="only the cases the test suite leaves out")
    args = ap.parse_args(argv)
    cases = [(c, check_case) for c in hidden_cases()
             if not (args.quick and c.name in SUITE_CASES)]
    cases += [(c, check_control) for c in PHONE_CONTROLS
              if not (args.quick and c.name in SUITE_CONTROLS)]
    cases += [(SimpleNamespace(name=f"plugin_{r}", rate=r, expected="engine_mount"),
               check_plugin) for r in PLUGIN_CHAINS if not (args.quick and r in SUITE_RATES)]
    cases += [(SimpleNamespace(name=f"indep_{k}", key=k, expected=str(c.expected)), check_indep)
              for k, (c, _) in INDEP_CASES.items() if not (args.quick and k in SUITE_KEYS)]
    cases += [(SimpleNamespace(name=f"roadfit_{c}", chain=c, expected="bump"), check_roadfit)
              for c in CLI_CHAINS if not (args.quick and c in SUITE_CLI_CHAINS)]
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
