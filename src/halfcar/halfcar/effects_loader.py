"""Turn a scenario's ``effects:`` and ``effect_files:`` into effect instances.

The effect library (:mod:`halfcar.effects`) owns the :class:`Effect` base
class and its registry; this module only resolves names: built-in effects
first, then classes defined in the user's ``effect_files`` (any class with a
``name`` and ``parameters``, usually an :class:`Effect` subclass).
"""

from __future__ import annotations

import hashlib
import importlib.util
import inspect
import sys
from pathlib import Path


def _library():
    try:
        from . import effects as lib
    except ImportError:  # pragma: no cover - the package always exists
        return None
    return lib


def builtin_effects() -> dict:
    """Name -> effect class of the library's registry (empty before the library lands)."""
    lib = _library()
    if lib is None:
        return {}
    names = getattr(lib, "available_effects", None)
    get = getattr(lib, "effect_class", None)
    if callable(names) and callable(get):
        return {n: get(n) for n in names()}
    for attr in ("REGISTRY", "EFFECTS", "registry"):
        reg = getattr(lib, attr, None)
        if callable(reg):
            reg = reg()
        if isinstance(reg, dict):
            return dict(reg)
    return {}


def _is_effect_class(obj) -> bool:
    if not inspect.isclass(obj):
        return False
    lib = _library()
    base = getattr(lib, "Effect", None) if lib else None
    if base is not None:
        return issubclass(obj, base) and obj is not base and not inspect.isabstract(obj)
    return isinstance(getattr(obj, "name", None), str) and hasattr(obj, "parameters")


def load_effect_file(path) -> dict:
    """Import a user's ``.py`` file and return its effect classes by name."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"effect file not found: {path}")
    lib = _library()
    loader = (getattr(lib, "load_effects_from_file", None) or getattr(lib, "load_effect_file", None)
              if lib else None)
    if loader is not None and loader is not load_effect_file:
        found = loader(path)
        if isinstance(found, dict):
            return found
        return {c.name: c for c in (found if isinstance(found, (list, tuple)) else [found])}
    digest = hashlib.sha1(str(path.resolve()).encode()).hexdigest()[:10]
    modname = f"halfcar_user_effect_{path.stem}_{digest}"
    spec = importlib.util.spec_from_file_location(modname, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[modname] = module
    try:
        spec.loader.exec_module(module)
    except Exception as exc:
        raise ValueError(f"effect file {path}: import failed: {type(exc).__name__}: {exc}") \
            from exc
    found = {obj.name: obj for obj in vars(module).values()
             if _is_effect_class(obj) and obj.__module__ == modname}
    if not found:
        raise ValueError(f"effect file {path}: defines no effect class (a class with a "
                         "'name' and 'parameters', subclassing halfcar.effects.Effect)")
    return found


def available_effects(effect_files=()) -> dict:
    """Name -> class over the library and the given user files (user files win)."""
    out = builtin_effects()
    for f in effect_files:
        out.update(load_effect_file(f))
    return out


def make_effect(cls, values: dict, *, source: str = "effects"):
    """Instantiate an effect class with parameter values, checking names and bounds."""
    params = dict(getattr(cls, "parameters", {}) or {})
    unknown = sorted(set(values) - set(params))
    if unknown:
        raise ValueError(f"{source}: effect {cls.name!r} has no parameter {unknown[0]!r}; "
                         f"it has {sorted(params)}")
    for k, v in values.items():
        spec = params[k]
        lo, hi = getattr(spec, "lower", None), getattr(spec, "upper", None)
        if lo is not None and hi is not None and not (lo <= v <= hi):
            raise ValueError(f"{source}: effect {cls.name}.{k} = {v!r} is outside its bounds "
                             f"[{lo}, {hi}] {getattr(spec, 'unit', '')}".rstrip())
    return cls(**values)


def build_effects(scenario) -> list:
    """Effect instances for a scenario's ``effects:`` list."""
    if not scenario.effects:
        return []
    known = available_effects(scenario.effect_files)
    out = []
    for i, e in enumerate(scenario.effects):
        if e.name not in known:
            raise ValueError(f"{scenario.source}: effects[{i}].name: unknown effect {e.name!r}; "
                             f"known: {sorted(known)}")
        out.append(make_effect(known[e.name], e.values,
                               source=f"{scenario.source}: effects[{i}]"))
    return out
