"""A CLI like the tools users know (issue 12, item 7): ros2-bag-info layout, --version, node
--help that starts nothing, units in option names or values, progress lines in logs, DOE
plots in natural units."""

import io
import re
import subprocess
import sys
import time

import numpy as np
import pytest

from halfcar.cli import main


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    d = tmp_path_factory.mktemp("conv") / "drive"
    assert main(["bag", "record", "--from-sim", "-o", str(d), "--imu-rate", "50",
                 "--speed", "10km/h"]) == 0
    return d


def test_bag_info_is_laid_out_like_ros2_bag_info(bag, capsys):
    capsys.readouterr()
    assert main(["bag", "info", str(bag)]) == 0
    out = capsys.readouterr().out.splitlines()
    heads = [line[:19] for line in out]
    for h in ("Files:", "Bag size:", "Storage id:", "Duration:", "Start:", "End:",
              "Messages:", "Topic information:"):
        assert f"{h:<19}" in heads
    assert out[0] == "Files:             drive.db3"
    assert re.fullmatch(r"Bag size:\s+\d+\.\d (KiB|MiB)", out[1])
    assert re.fullmatch(r"Duration:\s+\d+\.\d{9}s", out[3])
    # dates, not epoch seconds alone (the simulator's stamps start at the epoch)
    assert re.fullmatch(r"Start:\s+Jan 01 1970 00:00:00\.\d{9} UTC \(\d+\.\d{9}\)", out[4])
    topics = [line for line in out if "Topic: " in line]
    assert len(topics) == 6  # /imu and five /truth topics
    # columns aligned: every "| Type:" and "| Count:" at the same place
    assert len({t.index("| Type:") for t in topics}) == 1
    assert len({t.index("| Count:") for t in topics}) == 1
    imu = next(t for t in topics if "Topic: /imu " in t)
    assert "Type: sensor_msgs/msg/Imu" in imu and "Serialization Format: cdr" in imu


def test_version(capsys):
    from importlib.metadata import version

    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"halfcar {version('halfcar')}"


@pytest.mark.parametrize("module, expect", [
    ("halfcar_estimator.estimator_node", "ros2 run halfcar_estimator estimator"),
    ("halfcar_estimator.residual_monitor_node", "window"),
    ("halfcar_sim.simulator_node", "road.bump.height"),
    ("halfcar_optimizer.optimizer_node", "levels"),
])
def test_node_help_prints_parameters_and_starts_no_node(module, expect):
    pytest.importorskip("rclpy")
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", module, "--help"], capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 0 and expect in p.stdout and "usage:" in p.stdout
    assert time.perf_counter() - t0 < 30  # it returned: no node spinning


def test_units_in_option_values_and_names(tmp_path, capsys):
    from halfcar.io import bag_read

    out = tmp_path / "tilted"
    assert main(["bag", "record", "--from-sim", "-o", str(out), "--no-truth", "--speed",
                 "3mph", "--mount-rpy-deg", "0,10,0"]) == 0
    assert bag_read.read_imu(out).meta["topic"] == "/imu"
    capsys.readouterr()
    with pytest.raises(SystemExit):
        main(["bag", "record", "-h"])
    text = capsys.readouterr().out
    assert "--mount-rpy-deg" in text and "DEGREES" in text and "km/h" in text
    with pytest.raises(SystemExit):  # the importer names the unit of its mount too
        main(["import", "-h"])
    assert "--mount-rpy-deg" in capsys.readouterr().out


def test_doe_progress_is_bars_on_a_terminal_and_lines_in_a_log():
    from halfcar.cli.doe import _Progress

    log = io.StringIO()
    p = _Progress(log)
    for d in range(0, 101):
        p("simulate DOE", d, 100)
    text = log.getvalue()
    assert "\r" not in text
    lines = text.splitlines()
    assert lines[0] == "[doe] simulate DOE: 0/100 (0 %)"
    assert lines[-1] == "[doe] simulate DOE: 100/100 (100 %)" and len(lines) == 11

    class Tty(io.StringIO):
        def isatty(self):
            return True

    tty = Tty()
    p = _Progress(tty)
    for d in range(0, 11):
        p("simulate DOE", d, 10)
    assert "\r" in tty.getvalue()  # a tqdm bar


def test_doe_plots_are_in_natural_units():
    from halfcar.doe import plots
    from halfcar.doe.design import FactorSpace, full_factorial

    space = FactorSpace.around(None, ["kfs", "bf"], 20.0)
    coded = full_factorial(2, 3)
    natural = space.to_natural(coded)
    y = natural[:, 0] / 1e4 + natural[:, 1] / 1e3
    fig = plots.interactions_figure(coded, y, space.names, "peak_acceleration", natural)
    labels = [ax.get_xlabel() for ax in fig.axes if ax.get_xlabel()]
    assert "kfs (N/m)" in labels and "bf (N s/m)" in labels
    xs = np.concatenate([line.get_xdata() for ax in fig.axes for line in ax.get_lines()])
    assert xs.min() > 1000  # natural stiffness / damping values, not -1..+1
    legends = [t.get_text() for ax in fig.axes if ax.get_legend()
               for t in ax.get_legend().get_texts()]
    assert any(t.startswith("kfs = ") and "e+04" not in t for t in legends)
    fig2 = plots.main_effects_figure(coded, natural, {"peak_acceleration": y}, space.names)
    assert {"kfs (N/m)", "bf (N s/m)"} <= {ax.get_xlabel() for ax in fig2.axes}


def test_interaction_figures_drawn_on_one_figure_equal_new_figures(tmp_path):
    """Redrawing one figure for the next response (the report's way) gives the same PNG as a
    new figure per response, pixel for pixel."""
    from PIL import Image

    from halfcar.doe import plots
    from halfcar.doe.design import FactorSpace, full_factorial

    space = FactorSpace.around(None, ["kfs", "bf", "br"], 20.0)
    coded = full_factorial(3, 3)
    natural = space.to_natural(coded)
    ys = [natural[:, 0] / 1e4 + natural[:, 1] / 1e3, (coded[:, 2] - 0.3 * coded[:, 0]) ** 2]
    names = ["peak_acceleration", "peak_pitch"]
    one = plots.interactions_many([tmp_path / f"one_{n}.png" for n in names], coded, ys,
                                  space.names, names, natural)
    new = [plots.interactions(tmp_path / f"new_{n}.png", coded, y, space.names, n, natural)
           for y, n in zip(ys, names, strict=True)]
    pix = [[np.asarray(Image.open(p)) for p in ps] for ps in (one, new)]
    assert not np.array_equal(pix[1][0], pix[1][1])  # the two responses draw differently
    for a, b in zip(*pix, strict=True):
        assert np.array_equal(a, b)


def test_bag_play_says_what_it_waits_for(bag, capsys):
    pytest.importorskip("rclpy")
    assert main(["bag", "play", str(bag), "--topics", "/imu", "--wait-for-subscribers", "1",
                 "--wait-timeout", "0.5"]) == 2
    err = capsys.readouterr().err
    assert "waiting up to 0.5 s for 1 subscriber(s) on /imu" in err
    assert "waited 0.5 s" in err and "Traceback" not in err
