"""The ``ros2 run`` layout: colcon builds the four packages and the installed simulator runs.

SLOW-ish: one ``colcon build`` of the four ament_python packages into a
temporary directory (module-scoped fixture; about 5 s here, < 30 s on a loaded
machine). It uses pip's colcon from the venv, whose scripts get the venv's
python as shebang (Debian's colcon would write /usr/bin/python3).

The executables checked are read from each package's ``setup.py``
``console_scripts``, so a new node is covered without editing this test.
"""

from __future__ import annotations

import ast
import fcntl
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest
from rosutil import BIN, Listener, NodeProcess, ros_env

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
PACKAGES = sorted(p.name for p in SRC.iterdir() if (p / "package.xml").exists())
PYVER = sysconfig.get_python_version()

pytestmark = pytest.mark.colcon


def console_scripts(pkg: str) -> list[tuple[str, str]]:
    """``(name, "module:function")`` of a package's console scripts, read from its setup.py."""
    tree = ast.parse((SRC / pkg / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "setup":
            for kw in node.keywords:
                if kw.arg == "entry_points":
                    eps = ast.literal_eval(kw.value)
                    out = []
                    for item in eps.get("console_scripts", []):
                        name, _, target = item.partition("=")
                        out.append((name.strip(), target.strip()))
                    return out
    return []


EXECUTABLES = [(pkg, exe) for pkg in PACKAGES for exe, _ in console_scripts(pkg)]


@pytest.fixture(scope="session")
def install(tmp_path_factory) -> Path:
    # One build per test session, shared by the xdist workers (the first one to get the
    # lock builds; the others wait for it and reuse the install).
    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent
    base = root / "colcon"
    with open(root / "colcon.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            if not (base / "install.done").exists():
                shutil.rmtree(base, ignore_errors=True)
                base.mkdir()
                _build(base)
                (base / "install.done").touch()
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
    return base / "install"


def _build(base: Path) -> None:
    # Build from a copy so colcon's egg-info writes never touch the checkout that
    # other tests import from in parallel.
    src = base / "src"
    shutil.copytree(SRC, src, ignore=shutil.ignore_patterns(
        "__pycache__", "*.egg-info", "build", "install", "log"))
    env = dict(os.environ, COLCON_HOME=str(base / "colcon_home"))
    for var in ("AMENT_PREFIX_PATH", "COLCON_PREFIX_PATH", "CMAKE_PREFIX_PATH"):
        env.pop(var, None)
    cmd = [str(BIN / "colcon"), "--log-base", str(base / "log"), "build",
           "--base-paths", str(src), "--build-base", str(base / "build"),
           "--install-base", str(base / "install"), "--event-handlers", "console_direct-"]
    res = subprocess.run(cmd, cwd=base, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, f"colcon build failed:\n{res.stdout}\n{res.stderr}"


def test_every_package_declares_console_scripts():
    assert set(PACKAGES) >= {"halfcar", "halfcar_sim", "halfcar_estimator", "halfcar_optimizer"}
    assert set(EXECUTABLES) >= {("halfcar_sim", "simulator"), ("halfcar_estimator", "estimator"),
                                ("halfcar_estimator", "residual_monitor"),
                                ("halfcar_optimizer", "optimizer"), ("halfcar", "halfcar")}
    for pkg in PACKAGES:
        assert console_scripts(pkg), f"{pkg}/setup.py has no console_scripts"


@pytest.mark.parametrize("pkg, exe, target", [(pkg, exe, target) for pkg in PACKAGES
                                              for exe, target in console_scripts(pkg)])
def test_console_script_target_is_a_function_of_its_own_package(pkg, exe, target):
    # An entry point naming a missing module or function installs fine and fails only when
    # run; resolve every one here.
    import importlib

    module, _, func = target.partition(":")
    assert module.split(".")[0] == pkg, f"{exe}: {target} is outside package {pkg}"
    assert callable(getattr(importlib.import_module(module), func, None)), f"{exe}: {target}"


@pytest.mark.parametrize("pkg", PACKAGES)
def test_package_is_indexed_and_its_manifest_installed(install, pkg):
    assert (install / pkg / "share" / "ament_index" / "resource_index" / "packages" / pkg).is_file()
    assert (install / pkg / "share" / pkg / "package.xml").read_text() == \
        (SRC / pkg / "package.xml").read_text()


@pytest.mark.parametrize("pkg, exe", EXECUTABLES)
def test_executable_is_where_ros2_run_looks_and_uses_the_venv_python(install, pkg, exe):
    path = install / pkg / "lib" / pkg / exe
    assert path.is_file(), f"missing {path}"
    assert os.access(path, os.X_OK)
    shebang = path.read_text().splitlines()[0]
    assert shebang == f"#!{sys.executable}", shebang


def test_simulator_params_file_is_installed(install):
    installed = install / "halfcar_sim" / "share" / "halfcar_sim" / "config" / "simulator.yaml"
    assert installed.read_text() == (SRC / "halfcar_sim" / "config" / "simulator.yaml").read_text()


def test_installed_simulator_runs_from_the_install_and_publishes(install):
    from sensor_msgs.msg import Imu

    site = [str(install / pkg / "lib" / f"python{PYVER}" / "site-packages") for pkg in PACKAGES]
    env = {"PYTHONPATH": os.pathsep.join(site + [os.environ.get("PYTHONPATH", "")])}
    # The install's modules win over the checkout's editable install.
    probe = subprocess.run([sys.executable, "-c", "import halfcar_sim, halfcar; "
                            "print(halfcar_sim.__file__); print(halfcar.__file__)"],
                           env=ros_env(env), capture_output=True, text=True, check=True)
    assert all(line.startswith(str(install)) for line in probe.stdout.split()), probe.stdout

    exe = install / "halfcar_sim" / "lib" / "halfcar_sim" / "simulator"
    params_file = install / "halfcar_sim" / "share" / "halfcar_sim" / "config" / "simulator.yaml"
    with Listener("layout_listener") as ls:
        imu = ls.subscribe("imu", Imu)
        with NodeProcess([str(exe)], {"rate_factor": 0.0, "wait_for_subscribers": 1,
                                      "publish_truth": False, "imu.frame_id": "installed"},
                         params_file=params_file, env=env) as node:
            ls.spin_for_count(imu, 5)
            assert node.wait() == 0, node.output
    assert imu[0].header.frame_id == "installed"
    # The shipped file has the phone's noise: its accelerometer variance is advertised.
    assert imu[0].linear_acceleration_covariance[0] == pytest.approx(0.03 ** 2)
