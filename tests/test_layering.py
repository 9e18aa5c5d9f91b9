"""The core's layers are its folders: every import goes down, never up; no circles; no ROS.

``src/halfcar/halfcar`` holds one sub-package per layer (docs/architecture.md draws them).
A package imports only packages of lower layers, or itself -- at module level or lazily
inside a function (both run the same code): the test names each climb with its file and
line. There is no exceptions list. A new package must be given a layer here (a decision,
not a default); a new module in a package inherits its package's layer.
"""

import ast
import importlib
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
CORE = SRC / "halfcar" / "halfcar"
ROOT = SRC.parent

#: Bottom to top. A package may import itself and the packages of the layers below it.
LAYERS = (
    ("common: budget, outputs, BLAS threads, checked settings", ["common"]),
    ("the vehicle and the road", ["vehicle", "roads"]),
    ("physical effects", ["effects"]),
    ("simulation", ["sim"]),
    ("files in and out; online estimation", ["io", "estimation"]),
    ("calibration; design of experiments", ["calibration", "doe"]),
    ("analysis: compare, events, diagnose, monitor", ["analysis"]),
    ("the model-improvement loop", ["loop"]),
    ("reports", ["reports"]),
    ("front end", ["cli"]),
    ("the public API (lazy names of the layers below)", ["halfcar"]),
)
#: ROS packages the core must never import (the nodes adapt the core to ROS, not the reverse).
ROS = ("rclpy", "rcl_interfaces", "sensor_msgs", "geometry_msgs", "std_msgs", "diagnostic_msgs",
       "builtin_interfaces", "launch", "launch_ros", "ament_index_python", "rosidl_runtime_py",
       "rosbag2_py", "message_filters", "tf2_ros")
#: The node packages: above everything in the core; only the CLI reaches them (lazily).
NODE_PACKAGES = ("halfcar_sim", "halfcar_estimator", "halfcar_optimizer")
#: Modules that may hand on names defined elsewhere: the documented public API, and the
#: effect plug-in API of docs/effects.md (``from halfcar.effects import Effect, ...``).
#: A package's ``__init__`` may also present its own modules' names (one namespace, as
#: ``scipy.signal`` does); nothing else re-exports.
FACES = {"halfcar", "halfcar.effects"}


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
            for a in node.names:  # ``from halfcar.common import budget`` imports a module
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
                    name = v.value
                    out.append((node.lineno, relative(1, name[1:]) if name.startswith(".")
                                else name))
    return out


def package_of(mod: str) -> str:
    """``halfcar.calibration.fit`` -> ``calibration``; the top-level ``halfcar`` -> itself."""
    return mod.split(".")[1] if mod.count(".") else mod


def _layer_of(mod: str) -> int:
    pkg = package_of(mod)
    for i, (_, members) in enumerate(LAYERS):
        if pkg in members:
            return i
    raise KeyError(mod)


def _graph():
    mods = _modules()
    known = set(mods)
    edges = []
    for mod, path in mods.items():
        for line, target in imports_of(path, known):
            edges.append((mod, path, line, target))
    return mods, known, edges


def test_every_module_lies_in_a_package_with_a_layer():
    mods = _modules()
    flat = [m for m, p in mods.items() if p.parent == CORE and p.name != "__init__.py"]
    assert not flat, f"modules directly in halfcar/: put them in a package: {flat}"
    missing = []
    for mod in mods:
        try:
            _layer_of(mod)
        except KeyError:
            missing.append(mod)
    assert not missing, f"give these packages a layer in LAYERS: {missing}"


def climbs(edges, known) -> list:
    """Imports of a package of the same or a higher layer (``file:line: ...`` each)."""
    out = []
    for mod, path, line, target in edges:
        if not target.startswith("halfcar.") and target != "halfcar":
            continue
        target = _resolve(target, known)
        if package_of(target) == package_of(mod):
            continue
        lo, hi = _layer_of(mod), _layer_of(target)
        if hi < lo:
            continue
        out.append(f"{path.relative_to(SRC)}:{line}: {mod} ({LAYERS[lo][0]}) imports "
                   f"{target} ({LAYERS[hi][0]})")
    return out


def test_no_package_imports_a_package_of_its_own_layer_or_above():
    _, known, edges = _graph()
    found = climbs(edges, known)
    assert not found, "imports that climb a layer:\n" + "\n".join(found)


def test_a_lazy_climb_is_caught():
    """The solver importing the experiment inside a function would be a climb."""
    known = set(_modules())
    path = CORE / "sim" / "solver.py"
    src = ("def f():\n    from halfcar.loop.experiment import Experiment\n"
           "    from halfcar.vehicle.model import modes\n")
    edges = [("halfcar.sim.solver", path, line, t) for line, t in imports_of(path, known, src)]
    found = climbs(edges, known)
    assert len(found) == 1 and "halfcar.sim.solver (simulation) imports halfcar.loop" in found[0]


def test_two_packages_of_one_layer_do_not_import_each_other():
    known = set(_modules())
    path = CORE / "io" / "scenario.py"
    src = "from halfcar.estimation.mount import level_rotation\n"
    edges = [("halfcar.io.scenario", path, line, t) for line, t in imports_of(path, known, src)]
    assert len(climbs(edges, known)) == 1


def _cycles(graph: dict) -> list:
    """Strongly connected components of more than one module (Tarjan), or a self-loop."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10_000))
    for v in list(graph):
        if v not in index:
            visit(v)
    return out


def _module_graph():
    mods, known, edges = _graph()
    graph = {m: set() for m in mods}
    for mod, _, _, target in edges:
        if target.startswith("halfcar."):
            t = _resolve(target, known)
            # importing ``a.b.c`` runs ``a/__init__`` and ``a/b/__init__`` too; a package's
            # face importing its own modules is not a circle with them
            if t != mod and not (mod != "halfcar" and t.startswith(mod + ".")):
                graph[mod].add(t)
    return graph


def test_the_import_graph_has_no_circles():
    found = _cycles(_module_graph())
    assert not found, "import circles (modules that import each other):\n" + "\n".join(
        " <-> ".join(c) for c in found)


def test_a_circle_is_caught():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _cycles(graph) == [["a", "b", "c"]]


def test_the_core_never_imports_ros_and_only_the_cli_reaches_the_nodes():
    _, _, edges = _graph()
    bad = []
    for mod, path, line, target in edges:
        top = target.partition(".")[0]
        if top in ROS or (top in NODE_PACKAGES and package_of(mod) != "cli"):
            bad.append(f"{path.relative_to(SRC)}:{line}: {mod} imports {target}")
    assert not bad, "\n".join(bad)


def _reexports(path: Path, mod: str, known) -> list:
    """Names a module imports from another module and hands on (in ``__all__`` or never used
    in the module itself)."""
    tree = ast.parse(path.read_text())
    imported = {}
    for node in tree.body:
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("halfcar"):
            for a in node.names:
                full = f"{node.module}.{a.name}"
                if _resolve(full, known) != full:  # a name, not a module
                    imported[a.asname or a.name] = (node.lineno, node.module)
    used = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)} | {
        n.value.id for n in ast.walk(tree)
        if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name)}
    listed = set()
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "__all__"
                                                for t in node.targets):
            listed = {e.value for e in getattr(node.value, "elts", [])
                      if isinstance(e, ast.Constant)}
    out = []
    for name, (line, source) in imported.items():
        own = path.name == "__init__.py" and source.startswith(mod + ".")
        if (name in listed or name not in used) and not own:
            out.append(f"{path.relative_to(SRC)}:{line}: {mod} hands on {name} from {source}")
    return out


def test_no_module_hands_on_another_modules_names():
    mods = _modules()
    known = set(mods)
    found = []
    for mod, path in mods.items():
        if mod not in FACES:
            found += _reexports(path, mod, known)
    assert not found, "import each name from where it lives:\n" + "\n".join(found)


def test_the_diagnose_walk_goes_down():
    """cli.diagnose reaches the solver through the experiment, one layer down at a time."""
    _, known, edges = _graph()
    deps = {}
    for mod, _, _, target in edges:
        if target.startswith("halfcar."):
            deps.setdefault(mod, set()).add(_resolve(target, known))
    walk = ["halfcar.cli.diagnose", "halfcar.loop.experiment", "halfcar.analysis.diagnose",
            "halfcar.calibration.fit", "halfcar.calibration.problem",
            "halfcar.calibration.alignment", "halfcar.sim.solver"]
    for a, b in zip(walk, walk[1:], strict=False):
        assert b in deps[a], f"{a} does not import {b}"
        assert _layer_of(b) <= _layer_of(a)
    assert "halfcar.analysis.diagnose" not in deps["halfcar.cli.diagnose"]  # via the experiment


@pytest.mark.parametrize("source, expected", [
    ("def f():\n    from halfcar.analysis.diagnose import diagnose\n",
     ["halfcar.analysis.diagnose"]),
    ("from halfcar.common import budget\n", ["halfcar.common.budget"]),
    ("from .fit import FitResult\n", ["halfcar.calibration.fit"]),
    ("import importlib\nimportlib.import_module('halfcar.loop.lab')\n",
     ["importlib", "halfcar.loop.lab"]),
])
def test_the_import_reader_sees_lazy_and_relative_imports(source, expected):
    known = set(_modules())
    found = [t if t == "importlib" else _resolve(t, known)
             for _, t in imports_of(CORE / "calibration" / "_probe.py", known, source)]
    assert found == expected


# -- what users' own files import keeps working -------------------------------------------------
def _docs_plugin() -> str:
    """The plug-in of docs/effects.md ("Write your own effect in one file"), verbatim."""
    text = (ROOT / "docs" / "effects.md").read_text()
    start = text.index("`my_effects.py`:")
    return text[text.index("```python\n", start) + 10:text.index("```\n", start + 30)]


def test_an_effect_plugin_written_from_the_docs_still_loads(tmp_path):
    from halfcar.effects import load_effects_from_file

    code = _docs_plugin()
    assert "from halfcar.effects import (Effect, EffectParameter, suspension_compression" in code
    path = tmp_path / "my_effects.py"
    path.write_text(code)
    (effect,) = load_effects_from_file(path)
    assert effect.name == "leaf_friction"
    assert set(effect.parameters) == {"f0", "mu", "v_eps"}


def test_the_documented_top_level_names_load():
    import halfcar

    for name in halfcar.__all__:
        assert getattr(halfcar, name) is getattr(importlib.import_module(
            halfcar._LAZY[name]), name)


@pytest.mark.parametrize("path", sorted((ROOT / "scenarios").glob("*.yaml")), ids=lambda p: p.name)
def test_the_bundled_scenarios_still_load(path):
    from halfcar.io.scenario import load_scenario

    scenario = load_scenario(path)
    assert scenario.vehicle is not None


def test_import_halfcar_loads_no_layer():
    """``import halfcar`` (and so ``halfcar --help``) pays for no layer until a name is used."""
    code = ("import sys, halfcar; "
            "sys.exit(1 if [m for m in sys.modules if m.startswith('halfcar.')] else 0)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
