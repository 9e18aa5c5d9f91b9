"""Every public name of the core and the node packages carries a docstring (issue 17).

An ``ast`` walk over the four package roots: every module has a module docstring, and so
does every public module-level function and class and every public method of a public
class (public: the name does not start with ``_``). A property's setter or deleter and a
``typing.overload`` stub share the documented name and are not asked for one of their own.
The failure message names every offender as ``file:line:name``.
"""

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"
ROOT = SRC.parent
ROOTS = (
    SRC / "halfcar" / "halfcar",
    SRC / "halfcar_sim",
    SRC / "halfcar_estimator",
    SRC / "halfcar_optimizer",
)

def _is_secondary(node) -> bool:
    """A property setter/deleter or an ``overload`` stub: documented under its main name."""
    for d in getattr(node, "decorator_list", ()):
        if isinstance(d, ast.Attribute) and d.attr in ("setter", "deleter"):
            return True
        if (isinstance(d, ast.Name) and d.id == "overload") or (
                isinstance(d, ast.Attribute) and d.attr == "overload"):
            return True
    return False


def offenders_in(path: Path, source: str | None = None) -> list:
    """``file:line:name`` of the module and each public definition without a docstring."""
    rel = path.relative_to(ROOT).as_posix()
    tree = ast.parse(path.read_text() if source is None else source, str(path))
    out = []
    if ast.get_docstring(tree) is None:
        out.append(f"{rel}:1:<module>")

    def walk(node, prefix):
        for n in ast.iter_child_nodes(node):
            if not isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                continue
            if n.name.startswith("_") or _is_secondary(n):
                continue
            if ast.get_docstring(n) is None:
                out.append(f"{rel}:{n.lineno}:{prefix}{n.name}")
            if isinstance(n, ast.ClassDef):
                walk(n, f"{prefix}{n.name}.")

    walk(tree, "")
    return out


def _files() -> list:
    files = sorted(p for r in ROOTS for p in r.rglob("*.py"))
    assert files, "no sources found under the package roots"
    return files


def test_every_public_name_has_a_docstring():
    bad = [o for p in _files() for o in offenders_in(p)]
    assert not bad, f"{len(bad)} public names without a docstring:\n" + "\n".join(bad)


def test_the_walk_sees_a_missing_docstring():
    path = ROOTS[0] / "example.py"
    source = ('"""A module."""\n\n\ndef f():\n    pass\n\n\nclass C:\n    """C."""\n\n'
              '    def m(self):\n        pass\n\n    def _p(self):\n        pass\n\n\n'
              'def _g():\n    pass\n')
    rel = path.relative_to(ROOT).as_posix()
    assert offenders_in(path, source) == [f"{rel}:4:f", f"{rel}:11:C.m"]
    assert offenders_in(path, "x = 1\n") == [f"{rel}:1:<module>"]
