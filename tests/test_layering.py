"""The core's layers: every import goes down (or sideways), never up; the core never imports ROS.

The walk from ``halfcar diagnose`` to the solver is cli -> experiment -> diagnose -> fit ->
problem/alignment -> solver: each step one layer down. An import from a higher layer (at
module level or lazily inside a function: both run the same code) is a climb; the test names
each one with its file and line. A new module must be given a layer here (a decision, not a
default).
"""

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
CORE = SRC / "halfcar" / "halfcar"

#: Bottom to top. A module may import modules of its own layer or of layers below it.
LAYERS = (
    ("foundation", ["params", "paramspec", "model", "road", "sensor", "noisemodel", "budget",
                    "criterion",
                    "outputs",
                    "sparse", "effects", "doe.desirability", "doe.iso2631",
                    "doe.regression"]),
    ("dynamics", ["response", "solver", "nonlinear", "imu", "halfcar"]),
    ("data: files, scenarios, simulated drives, estimators, DOE",
     ["scenario", "effects_loader", "bagio", "bagplay", "importers", "resample",
      "speedprofile", "drive", "estimation", "doe"]),
    ("the measured drive", ["measured"]),
    ("the model side of a drive", ["alignment"]),
    ("the least-squares problem", ["problem"]),
    ("calibration", ["fit", "roadfit"]),
    ("comparison", ["compare", "events"]),
    ("diagnosis", ["diagnose"]),
    ("the experiment", ["experiment"]),
    ("tools on the experiment", ["lab", "monitor", "story", "validation"]),
    ("front ends", ["cli"]),
)
#: ROS packages the core must never import (the nodes adapt the core to ROS, not the reverse).
ROS = ("rclpy", "rcl_interfaces", "sensor_msgs", "geometry_msgs", "std_msgs", "diagnostic_msgs",
       "builtin_interfaces", "launch", "launch_ros", "ament_index_python", "rosidl_runtime_py",
       "rosbag2_py", "message_filters", "tf2_ros")
#: The node packages: above everything in the core; only the CLI reaches them (lazily).
NODE_PACKAGES = ("halfcar_sim", "halfcar_estimator", "halfcar_optimizer")
#: Climbs that need an edit in a file another engineer owns this round, with the edit. Each
#: entry must still exist (a stale entry fails), so the list only shrinks.
KNOWN_CLIMBS: dict = {}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(CORE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict:
    return {_module_name(p): p for p in sorted(CORE.rglob("*.py"))}


def _resolve(name: str, known) -> str:
    """The longest known module that ``name`` is or lies in (``a.b.C`` -> ``a.b``)."""
    while name and name not in known:
        name = name.rpartition(".")[0]
    return name


def imports_of(path: Path, known, source: str | None = None) -> list:
    """``(line, absolute module)`` of every import in a file: module level, in functions,
    ``importlib.import_module("...")`` with a constant name and PEP 562 ``_LAZY`` tables."""
    mod = _module_name(path)
    package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    tree = ast.parse(path.read_text() if source is None else source, str(path))
    out = []

    def relative(level, name):
        base = package.split(".")
        if level > 1:
            base = base[: len(base) - (level - 1)]
        return ".".join(base + ([name] if name else []))

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = relative(node.level, node.module) if node.level else node.module
            for a in node.names:  # ``from . import budget`` imports a module
                full = f"{base}.{a.name}"
                out.append((node.lineno, full if _resolve(full, known) == full else base))
        elif (isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(
                node.func, "id", None)) == "import_module" and node.args
              and isinstance(node.args[0], ast.Constant)):
            name = node.args[0].value
            out.append((node.lineno, relative(1, name[1:]) if name.startswith(".") else name))
        elif (isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "_LAZY"
                                                   for t in node.targets)
              and isinstance(node.value, ast.Dict)):
            for v in node.value.values:
                if isinstance(v, ast.Constant) and isinstance(v.value, str):
                    out.append((node.lineno, relative(1, v.value.lstrip("."))))
    return out


def _layer_of(mod: str) -> int:
    """Index of the layer of ``halfcar.x.y`` (its most specific entry in :data:`LAYERS`)."""
    name = mod.removeprefix("halfcar.") if mod != "halfcar" else "halfcar"
    while name:
        for i, (_, members) in enumerate(LAYERS):
            if name in members:
                return i
        name = name.rpartition(".")[0]
    raise KeyError(mod)


def _graph():
    mods = _modules()
    known = set(mods)
    edges = []
    for mod, path in mods.items():
        for line, target in imports_of(path, known):
            edges.append((mod, path, line, target))
    return mods, known, edges


def test_every_core_module_has_a_layer():
    missing = []
    for mod in _modules():
        try:
            _layer_of(mod)
        except KeyError:
            missing.append(mod)
    assert not missing, f"give these modules a layer in LAYERS: {missing}"


def climbs(edges, known, allowed=()) -> tuple[list, set]:
    """Imports from a higher layer (``file:line: ...`` each) and the ``allowed`` ones met."""
    out, seen = [], set()
    for mod, path, line, target in edges:
        if not target.startswith("halfcar.") and target != "halfcar":
            continue
        target = _resolve(target, known)
        lo, hi = _layer_of(mod), _layer_of(target)
        if hi <= lo:
            continue
        key = (mod.removeprefix("halfcar."), target.removeprefix("halfcar."))
        if key in allowed:
            seen.add(key)
            continue
        out.append(f"{path.relative_to(SRC)}:{line}: {mod} ({LAYERS[lo][0]}) imports "
                   f"{target} ({LAYERS[hi][0]})")
    return out, seen


def test_no_module_imports_from_a_layer_above_it():
    mods, known, edges = _graph()
    found, seen = climbs(edges, known, KNOWN_CLIMBS)
    assert not found, "imports that climb a layer:\n" + "\n".join(found)
    stale = set(KNOWN_CLIMBS) - seen
    assert not stale, f"these known climbs are gone: delete them from KNOWN_CLIMBS: {stale}"


def test_a_lazy_climb_is_caught():
    """The solver importing the experiment inside a function would be a climb."""
    known = set(_modules())
    path = CORE / "solver.py"
    src = "def f():\n    from .experiment import Experiment\n    from .model import modes\n"
    edges = [("halfcar.solver", path, line, t) for line, t in imports_of(path, known, src)]
    found, _ = climbs(edges, known)
    assert len(found) == 1 and "halfcar.solver (dynamics) imports halfcar.experiment" in found[0]


def test_the_core_never_imports_ros_and_only_the_cli_reaches_the_nodes():
    mods, known, edges = _graph()
    bad = []
    for mod, path, line, target in edges:
        top = target.partition(".")[0]
        if top in ROS or (top in NODE_PACKAGES and _layer_of(mod) != len(LAYERS) - 1):
            bad.append(f"{path.relative_to(SRC)}:{line}: {mod} imports {target}")
    assert not bad, "\n".join(bad)


def test_the_diagnose_walk_goes_down():
    """cli.diagnose reaches the solver through the experiment, one layer down at a time."""
    mods, known, edges = _graph()
    deps = {}
    for mod, _, _, target in edges:
        if target.startswith("halfcar."):
            deps.setdefault(mod, set()).add(_resolve(target, known))
    walk = ["halfcar.cli.diagnose", "halfcar.experiment", "halfcar.diagnose", "halfcar.fit",
            "halfcar.problem", "halfcar.alignment", "halfcar.solver"]
    for a, b in zip(walk, walk[1:], strict=False):
        assert b in deps[a], f"{a} does not import {b}"
        assert _layer_of(b) <= _layer_of(a)
    assert "halfcar.diagnose" not in deps["halfcar.cli.diagnose"]  # only via the experiment


@pytest.mark.parametrize("source, expected", [
    ("def f():\n    from .diagnose import diagnose\n", ["halfcar.diagnose"]),
    ("from . import budget\n", ["halfcar.budget"]),
    ("from .fit import Drive\n", ["halfcar.fit"]),
    ("import importlib\nimportlib.import_module('halfcar.lab')\n", ["importlib", "halfcar.lab"]),
])
def test_the_import_reader_sees_lazy_and_relative_imports(source, expected):
    known = set(_modules())
    found = [t if t == "importlib" else _resolve(t, known)
             for _, t in imports_of(CORE / "_probe.py", known, source)]
    assert found == expected
