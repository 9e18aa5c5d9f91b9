"""`halfcar --help` lists every command without importing any (numpy/scipy stay unloaded)."""

import argparse
import importlib
import os
import subprocess
import sys
from pathlib import Path

from halfcar.cli import SUBCOMMANDS


def test_help_and_version_import_no_command_module_and_no_numpy():
    code = ("import sys; from halfcar.cli import main\n"
            "for argv in (['--help'], ['--version']):\n"
            "    try:\n"
            "        main(argv)\n"
            "    except SystemExit:\n"
            "        pass\n"
            "bad = sorted(m for m in sys.modules if m.startswith(('numpy', 'scipy', "
            "'halfcar.cli.')))\n"
            "print('LOADED', bad)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert "LOADED []" in out.stdout
    for name in SUBCOMMANDS:
        assert f"    {name} " in out.stdout, name


def test_summaries_equal_the_commands_own_help():
    """The one-line summary of each command is the help its own module registers."""
    for name, (module, summary) in SUBCOMMANDS.items():
        sub = argparse.ArgumentParser().add_subparsers()
        importlib.import_module(module).register(sub)
        helps = {a.dest: a.help for a in sub._choices_actions}
        assert helps.get(name) == summary, (name, helps)


def test_a_command_is_built_in_full_only_when_named(capsys):
    from halfcar.cli import build_parser

    args = build_parser(["simulate", "--speed", "2"]).parse_args(["simulate", "--speed", "2"])
    assert callable(args.func)


def test_compare_loads_neither_pandas_nor_statsmodels(tmp_path):
    """`halfcar compare` (and so `diagnose`'s evidence) computes its Ljung-Box test itself:
    statsmodels' import, with pandas, was ~0.8 s of CPU of every such process."""
    bags = Path(__file__).resolve().parents[1] / "bags"
    code = ("import sys; from halfcar.cli import main\n"
            f"rc = main(['compare', {str(bags / 'suv_bump_10kmh')!r}, '--scenario', "
            f"{str(bags / 'suv_bump_10kmh.scenario.yaml')!r}, '--out', {str(tmp_path)!r}])\n"
            "print('RC', rc, 'LOADED', sorted(m for m in sys.modules "
            "if m.split('.')[0] in ('pandas', 'statsmodels')))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300, env={**os.environ, "MPLBACKEND": "Agg"})
    assert out.returncode == 0, out.stderr[-2000:]
    assert "RC 0 LOADED []" in out.stdout, out.stdout[-2000:]
    assert (tmp_path / "compare.json").exists()


def test_reading_a_bag_of_imu_and_truth_builds_no_typestore():
    """The overlap check builds rosbags' Jazzy typestore (~0.2 s) only for a topic it checks:
    a bag with only /imu and /truth/* (every bundled bag, every phone export) needs none."""
    bag = Path(__file__).resolve().parents[1] / "bags" / "suv_bump_10kmh"
    code = ("import sys; from pathlib import Path\n"
            "from halfcar.io.bag_read import read_imu\n"
            "from halfcar.cli._drives import topic_overlap_warnings\n"
            f"bag = Path({str(bag)!r}); imu = read_imu(bag)\n"
            "print('WARN', topic_overlap_warnings(bag, imu), 'LOADED', "
            "sorted(m for m in sys.modules if m.startswith('rosbags.typesys.stores.')))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "WARN [] LOADED []" in out.stdout, out.stdout
