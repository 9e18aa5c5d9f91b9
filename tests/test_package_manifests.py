"""Every package.xml lists what its Python code really imports (no ROS needed)."""

from __future__ import annotations

import ast
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGES = sorted(p.name for p in SRC.iterdir() if (p / "package.xml").exists())
#: Python module -> rosdep key, where the key is not simply ``python3-<module>``.
ROSDEP = {"yaml": "python3-yaml", "sklearn": "python3-sklearn",
          # pip-only: rosdistro's *-pip keys, or ours in rosdep/halfcar.yaml
          "rosbags": "python3-rosbags-pip", "filterpy": "python3-filterpy-pip",
          "pyDOE3": "python3-pydoe3-pip", "statsmodels": "python3-statsmodels-pip",
          "threadpoolctl": "python3-threadpoolctl-pip", "numba": "python3-numba-pip",
          "distributed": "python3-distributed-pip", "mcap": "python3-mcap-pip"}
#: ROS packages importable as modules of the same name.
ROS_SUFFIXES = ("_msgs", "_srvs", "_interfaces")
ROS_MODULES = {"rclpy", "ament_index_python", "rosidl_runtime_py", "launch", "launch_ros",
               "message_filters", "tf2_ros", "rosbag2_py"}


#: Imports a package makes lazily of a package that depends on it (declaring them would make
#: a dependency cycle): the core's ``halfcar bag play/record`` run the halfcar_sim adapter.
OPTIONAL = {"halfcar": {"halfcar_sim"}}


def imports(pkg: str) -> set[str]:
    """Top-level absolute imports anywhere in a package's modules (lazy ones included)."""
    out = set()
    for path in (SRC / pkg / pkg).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                out.update(a.name.split(".")[0] for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                out.add(node.module.split(".")[0])
    return out - set(sys.stdlib_module_names) - {pkg, "__future__"} - OPTIONAL.get(pkg, set())


def key_for(module: str) -> str:
    if module in ROS_MODULES or module.endswith(ROS_SUFFIXES) or module.startswith("halfcar"):
        return module
    return ROSDEP.get(module, f"python3-{module.lower()}")


def declared(pkg: str) -> set[str]:
    root = ET.parse(SRC / pkg / "package.xml").getroot()
    tags = ("depend", "exec_depend", "build_export_depend")
    return {e.text.strip() for t in tags for e in root.iter(t)}


@pytest.mark.parametrize("pkg", PACKAGES)
def test_package_xml_lists_every_imported_dependency(pkg):
    missing = sorted({key_for(m) for m in imports(pkg)} - declared(pkg))
    assert not missing, f"src/{pkg}/package.xml lacks <exec_depend> for {missing}"


def test_the_check_sees_the_simulator_imports():
    # Guard against a checker that finds nothing: the node imports these for sure.
    assert {"rclpy", "sensor_msgs", "geometry_msgs", "halfcar", "numpy"} <= imports("halfcar_sim")
