"""ROS packaging: launch files, one `/**` parameter file per node, rosdep keys that resolve,
and DDS sockets on loopback only (issue 12, item 6)."""

from __future__ import annotations

import ast
import os
import runpy
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml
from rosutil import LIST_SOCKETS

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
PACKAGES = ("halfcar", "halfcar_sim", "halfcar_estimator", "halfcar_optimizer")
LAUNCH = SRC / "halfcar_estimator" / "launch"
#: python3-* keys of rosdistro's rosdep/python.yaml this project uses (checked against
#: ros/rosdistro@662921b, 2026-08); anything else must be defined in rosdep/halfcar.yaml.
ROSDISTRO_KEYS = {"python3-numpy", "python3-scipy", "python3-yaml", "python3-matplotlib",
                  "python3-pandas", "python3-tqdm", "python3-markdown", "python3-pytest",
                  "python3-rosbags-pip", "python3-filterpy-pip", "python3-hypothesis"}
#: ROS packages (rosdep resolves them from the distribution, or they are ours).
ROS_PACKAGES = {"rclpy", "rcl_interfaces", "builtin_interfaces", "sensor_msgs", "geometry_msgs",
                "rosgraph_msgs", "std_srvs", "std_msgs", "diagnostic_msgs", "nav_msgs", "launch",
                "launch_ros", "ament_index_python", "tf2_ros", *PACKAGES}


def setup_kwargs(pkg: str) -> dict:
    """What a package's setup.py passes to setuptools.setup (run with setup() captured)."""
    import setuptools

    got = {}
    old, cwd = setuptools.setup, os.getcwd()
    setuptools.setup = lambda **kw: got.update(kw)
    try:
        os.chdir(SRC / pkg)
        runpy.run_path("setup.py")
    finally:
        setuptools.setup = old
        os.chdir(cwd)
    return got


def installed_files(pkg: str) -> dict[str, str]:
    """share-relative install path -> source path, from setup.py's data_files."""
    out = {}
    for dest, files in setup_kwargs(pkg).get("data_files", []):
        for f in files:
            assert (SRC / pkg / f).is_file(), f"{pkg}/setup.py installs missing {f}"
            out[f"{dest}/{Path(f).name}"] = f
    return out


def executables() -> set[tuple[str, str]]:
    out = set()
    for pkg in PACKAGES[1:]:
        for line in setup_kwargs(pkg)["entry_points"]["console_scripts"]:
            out.add((pkg, line.split("=")[0].strip()))
    return out


# -- parameter files ---------------------------------------------------------------------------
def _schemas():
    from halfcar_estimator import config as est
    from halfcar_estimator import monitor_config as mon
    from halfcar_sim import config as sim

    return {"halfcar_sim/config/simulator.yaml": (sim.SCHEMA, True),
            "halfcar_estimator/config/estimator.yaml": (est.SCHEMA, False),
            "halfcar_estimator/config/residual_monitor.yaml": (mon.SCHEMA, True)}


@pytest.mark.parametrize("rel", ["halfcar_sim/config/simulator.yaml",
                                 "halfcar_estimator/config/estimator.yaml",
                                 "halfcar_estimator/config/residual_monitor.yaml"])
def test_parameter_file_is_wildcard_keyed_valid_and_installed(rel):
    schema, complete = _schemas()[rel]
    doc = yaml.safe_load((SRC / rel).read_text())
    assert list(doc) == ["/**"] and list(doc["/**"]) == ["ros__parameters"]
    params = doc["/**"]["ros__parameters"]
    for name, value in params.items():
        schema.coerce(name, value)  # unknown names and bad values raise
    if complete:
        assert set(params) == set(schema.by_name), "every parameter, with its default"
        assert {n: schema.coerce(n, v) for n, v in params.items()} == {
            n: schema.coerce(n, v) for n, v in schema.defaults().items()} or rel.endswith(
            "simulator.yaml")  # the simulator file sets a phone's noise on purpose
    pkg, _, name = rel.partition("/")
    assert f"share/{pkg}/{name}" in installed_files(pkg)


def test_optimizer_parameter_file_is_the_defaults():
    from halfcar.doe.settings import DEFAULTS, config_from_settings

    rel = "halfcar_optimizer/config/optimizer.yaml"
    params = yaml.safe_load((SRC / rel).read_text())["/**"]["ros__parameters"]
    assert params.pop("scheduler") == ""  # where the simulations run: not a DOE setting
    assert set(params) == set(DEFAULTS)
    config_from_settings(params)
    assert "share/halfcar_optimizer/config/optimizer.yaml" in installed_files("halfcar_optimizer")


# -- launch files ------------------------------------------------------------------------------
def _calls(tree, name):
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "id", None) == name:
            yield {k.arg: k.value.value for k in node.keywords
                   if isinstance(k.value, ast.Constant)}, node


@pytest.mark.parametrize("launch, nodes", [
    ("sim_estimate.launch.py", {("halfcar_sim", "simulator"), ("halfcar_estimator", "estimator"),
                                ("halfcar_estimator", "residual_monitor")}),
    ("replay_estimate.launch.py", {("halfcar_estimator", "estimator")}),
])
def test_launch_file_starts_real_executables_with_installed_parameter_files(launch, nodes):
    path = LAUNCH / launch
    tree = ast.parse(path.read_text(), str(path))
    assert any(isinstance(n, ast.FunctionDef) and n.name == "generate_launch_description"
               for n in tree.body)
    found = {(kw["package"], kw["executable"]) for kw, _ in _calls(tree, "Node")}
    assert found == nodes and found <= executables()
    share = {k: v for p in PACKAGES[1:] for k, v in installed_files(p).items()}
    assert f"share/halfcar_estimator/launch/{launch}" in share
    # every config file a launch file names is installed under that package's share/
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "_config":
            pkg, name = (a.value for a in node.args)
            assert f"share/{pkg}/config/{name}" in share, (pkg, name)
    if launch.startswith("replay"):
        cmd = next(kw for kw, n in _calls(tree, "ExecuteProcess"))
        assert cmd == {"output": "screen"}
        assert "halfcar" in setup_kwargs("halfcar")["entry_points"]["console_scripts"][0]


def test_launch_files_run_where_launch_is_importable():
    pytest.importorskip("launch")
    pytest.importorskip("launch_ros")
    from launch import LaunchDescription
    from launch.launch_description_sources import PythonLaunchDescriptionSource

    for f in LAUNCH.glob("*.launch.py"):
        ld = PythonLaunchDescriptionSource(str(f)).try_get_launch_description_without_context()
        assert isinstance(ld, LaunchDescription) and ld.entities


# -- rosdep ------------------------------------------------------------------------------------
def test_every_rosdep_key_resolves():
    ours = yaml.safe_load((ROOT / "rosdep" / "halfcar.yaml").read_text())
    for key, rule in ours.items():
        assert key.endswith("-pip") and rule["ubuntu"]["pip"]["packages"]
    for pkg in PACKAGES:
        root = ET.parse(SRC / pkg / "package.xml").getroot()
        keys = {e.text.strip() for t in ("depend", "exec_depend", "test_depend",
                                         "build_depend") for e in root.iter(t)}
        unknown = keys - ROSDISTRO_KEYS - ROS_PACKAGES - set(ours)
        assert not unknown, f"src/{pkg}/package.xml: keys rosdep cannot resolve: {unknown}"
    doc = (ROOT / "docs" / "ros.md").read_text()
    assert "rosdep/halfcar.yaml" in doc and "rosdep install --from-paths src" in doc
    assert "sim_estimate.launch.py" in doc and "replay_estimate.launch.py" in doc


# -- DDS on loopback ---------------------------------------------------------------------------
PROBE = textwrap.dedent("""
    import os, time, rclpy
    from std_msgs.msg import String
    rclpy.init()
    n = rclpy.create_node("probe")
    n.create_publisher(String, "x", 10)
    time.sleep(0.5)
    """) + LIST_SOCKETS + textwrap.dedent("""
    n.destroy_node()
    rclpy.shutdown()
""")


def _bound(env):
    p = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 0, p.stderr
    return [line.split() for line in p.stdout.splitlines()]


def test_loopback_profile_binds_every_socket_to_127_0_0_1():
    pytest.importorskip("rclpy")
    if not Path("/proc/net/udp").exists():
        pytest.skip("needs Linux /proc/net")
    from halfcar_sim.dds import loopback_environment

    env = loopback_environment({**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"})
    socks = _bound(env)
    assert socks, "the probe node opened no socket"
    for proto, local in socks:
        addr = local.split(":")[0]
        assert proto in ("udp", "tcp") and addr == "0100007F", (proto, local)
    # a user's own profile wins
    own = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
           "FASTRTPS_DEFAULT_PROFILES_FILE": "/x.xml"}
    assert loopback_environment(own) == own
