"""Registry of effects by name, and loading a user's effect from a ``.py`` file."""

from __future__ import annotations

import hashlib
import importlib.util
import inspect
import re
import sys
from collections.abc import Iterable, Mapping
from pathlib import Path

from halfcar.effects.base import Effect, EffectError

_REGISTRY: dict[str, type[Effect]] = {}
_NAME = re.compile(r"^[a-z][a-z0-9_]*$")
#: Module-name prefix of a loaded user file (tells a plug-in from the library).
_USER_MODULE = "halfcar_user_effects_"
#: module name -> (sha1 of the file's text, classes) of every user file loaded
_LOADED: dict[str, tuple] = {}


def register_effect(cls: type[Effect] | None = None, *, replace: bool = False):
    """Register an :class:`Effect` subclass under ``cls.name`` (usable as a decorator).

    A second class under a name already taken is an error unless ``replace``
    (re-loading the same user file replaces its classes silently).
    """
    def _register(c):
        if not (isinstance(c, type) and issubclass(c, Effect)) or c is Effect:
            raise EffectError(f"only Effect subclasses can be registered; got {c!r}")
        name = getattr(c, "name", "")
        if not isinstance(name, str) or not _NAME.match(name):
            raise EffectError(f"effect class {c.__qualname__} needs a class attribute `name` in "
                              f"snake_case (e.g. name = 'my_effect'); got {name!r}")
        if not isinstance(c.parameters, Mapping):
            raise EffectError(f"effect {name!r}: `parameters` must be a mapping name -> "
                              "EffectParameter")
        old = _REGISTRY.get(name)
        same_origin = old is not None and (old.__module__, old.__qualname__) == (
            c.__module__, c.__qualname__)
        if old is not None and old is not c and not (replace or same_origin):
            raise EffectError(f"effect name {name!r} is already registered by "
                              f"{old.__module__}.{old.__qualname__}; pick another name")
        _REGISTRY[name] = c
        return c

    return _register if cls is None else _register(cls)


def available_effects() -> list[str]:
    """Names of every registered effect that diagnosis screens by default, sorted: the
    library's and the user's loaded files'. Opt-in families (an Effect with ``opt_in = True``,
    :mod:`halfcar.effects.generic`) are left out: they are asked for by name."""
    return sorted(n for n, c in _REGISTRY.items() if not getattr(c, "opt_in", False))


def registry() -> dict[str, type[Effect]]:
    """A copy of the registry: name -> effect class (built-ins and loaded user effects)."""
    return dict(_REGISTRY)


def effect_class(name: str) -> type[Effect]:
    """The registered class of effect ``name`` (built-in or loaded from a user file).

    Raises
    ------
    EffectError
        Naming the unknown name and every known one.
    """
    try:
        return _REGISTRY[name]
    except KeyError:
        raise EffectError(f"unknown effect {name!r}; available: {', '.join(sorted(_REGISTRY))}"
                          " (your own effects: list their .py file in the scenario's "
                          "effect_files or pass --effect-file)") from None


def is_user_effect(effect) -> bool:
    """True for an effect (class or instance) loaded from a user's file, not the library's.

    Parameters
    ----------
    effect : an :class:`Effect` subclass or instance.
    """
    cls = effect if isinstance(effect, type) else type(effect)
    return cls.__module__.startswith(_USER_MODULE)


def get_effect(name: str, **values) -> Effect:
    """An instance of the effect ``name`` with parameter ``values`` (defaults otherwise)."""
    return effect_class(name)(**values)


def load_effects_from_file(path) -> list[type[Effect]]:
    """Import a user's ``.py`` file and register every Effect subclass defined in it.

    Returns the registered classes. Loading the same file again replaces
    its classes (so an edited effect is picked up).
    """
    path = Path(path)
    if path.suffix != ".py":
        raise EffectError(f"effect file must be a .py file; got {str(path)!r}")
    if not path.is_file():
        raise EffectError(f"effect file {str(path)!r} does not exist")
    digest = hashlib.sha1(str(path.resolve()).encode()).hexdigest()[:10]
    modname = f"{_USER_MODULE}{path.stem}_{digest}"
    stamp = hashlib.sha1(path.read_bytes()).hexdigest()  # an edit changes it, a re-read not
    seen = _LOADED.get(modname)
    if seen is not None and seen[0] == stamp and all(
            _REGISTRY.get(c.name) is c for c in seen[1]):
        # the same file, unchanged, named twice (scenario and --effect-file): the classes
        # already registered stay, so instances made from them keep matching the registry
        return list(seen[1])
    spec = importlib.util.spec_from_file_location(modname, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[modname] = module
    try:
        spec.loader.exec_module(module)
    except Exception as exc:
        sys.modules.pop(modname, None)
        raise EffectError(f"effect file {str(path)!r} failed to import: "
                          f"{type(exc).__name__}: {exc}") from exc
    found = [obj for _, obj in inspect.getmembers(module, inspect.isclass)
             if issubclass(obj, Effect) and obj is not Effect and obj.__module__ == modname]
    if not found:
        raise EffectError(f"effect file {str(path)!r} defines no Effect subclass "
                          "(class MyEffect(halfcar.effects.Effect): name = '...')")
    out = [register_effect(c) for c in found]
    _LOADED[modname] = (stamp, tuple(out))
    return out


#: Alias used by :mod:`halfcar.effects.loader` (returns the list of registered classes).
load_effect_file = load_effects_from_file


def effect_from_spec(spec) -> Effect:
    """Build an effect from a scenario/CLI spec.

    Accepted forms: an :class:`Effect` instance; a name ``"coulomb_friction"``;
    ``"coulomb_friction:force_front=80,force_rear=40"``; a mapping
    ``{"name": "coulomb_friction", "force_front": 80}`` or, as the scenario file
    writes it, ``{"name": "coulomb_friction", "values": {"force_front": 80}}``; or a
    one-key mapping ``{"coulomb_friction": {"force_front": 80}}``.
    """
    if isinstance(spec, Effect):
        return spec
    if isinstance(spec, str):
        name, values = parse_spec_string(spec)
        return get_effect(name, **values)
    if isinstance(spec, Mapping):
        spec = dict(spec)
        if "name" in spec:
            name = spec.pop("name")
            values = spec.pop("values", None) or {}
            if not isinstance(values, Mapping):
                raise EffectError(f"effect {name!r}: 'values' must be a mapping parameter -> "
                                  f"value; got {values!r}")
            return get_effect(name, **{**spec, **values})
        if len(spec) == 1:
            (name, values), = spec.items()
            return get_effect(name, **dict(values or {}))
    raise EffectError(f"cannot read an effect from {spec!r}; use a name, 'name:k=v,...' or "
                      "{'name': ..., <parameter>: <value>}")


def parse_spec_string(spec: str) -> tuple[str, dict]:
    """``"name:param=value,param=value"`` -> ``(name, {param: value})`` (values float).

    The one reader of an effect spec string: the command line's ``--add`` and
    ``--candidates`` and a scenario's ``effects:`` entries written as strings. The name
    is not looked up here (a scenario checks it against its own namespace).

    Raises
    ------
    EffectError
        Naming the spec and the malformed item.
    """
    if not isinstance(spec, str):
        raise EffectError(f"effect spec must be text 'name:param=value,...'; got {spec!r}")
    name, _, rest = spec.partition(":")
    name = name.strip()
    if not _NAME.match(name):
        raise EffectError(f"effect spec {spec!r}: expected 'name' or 'name:param=value,...' "
                          f"with a snake_case name; got name {name!r}")
    values = {}
    for item in (s.strip() for s in rest.split(",")):
        if not item:
            continue
        key, eq, val = item.partition("=")
        key = key.strip()
        if not eq or not key:
            raise EffectError(f"effect spec {spec!r}: expected key=value, got {item!r}")
        if key in values:
            raise EffectError(f"effect spec {spec!r}: parameter {key} given twice")
        try:
            values[key] = float(val)
        except ValueError:
            raise EffectError(f"effect spec {spec!r}: value of {key} must be a "
                              f"number; got {val.strip()!r}") from None
    return name, values


def split_spec_list(text: str) -> list[str]:
    """Split a comma-separated list of effect specs: ``"a:x=1,y=2,b"`` -> ``["a:x=1,y=2", "b"]``.

    An item ``param=value`` (an ``=`` and no ``:``) continues the spec before it, so a list
    of names and a list of spec strings read alike.
    """
    out: list[str] = []
    for item in (s.strip() for s in (text or "").split(",")):
        if not item:
            continue
        if "=" in item and ":" not in item:
            if not out:
                raise EffectError(f"effect list {text!r}: {item!r} has no effect name before it")
            out[-1] += "," + item
        else:
            out.append(item)
    return out


def effects_from_specs(specs: Iterable) -> list[Effect]:
    """:func:`effect_from_spec` for each entry; duplicate names are an error."""
    out = [effect_from_spec(s) for s in specs or ()]
    names = [e.name for e in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise EffectError(f"effect(s) {dup} given more than once")
    return out
