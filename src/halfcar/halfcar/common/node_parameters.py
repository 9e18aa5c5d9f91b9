"""Schema of a node's ROS parameters, validated without ROS.

Every node declares its parameters from a list of :class:`Spec` and checks
each proposed value (from the command line, a params file or a runtime
``set_parameters``) with :func:`coerce_value`, so the rules live in one pure,
testable place and every rejection names the parameter, the rule and the value.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass

RELIABILITIES = ("reliable", "best_effort")


class ConfigError(ValueError):
    """A node parameter is invalid; the message names it and its value."""


@dataclass(frozen=True)
class Spec:
    """One ROS parameter: ``kind`` is float, int, str, bool or list (of names).

    ``rule`` returns an error text (without the name) for a bad value, or None.
    ``read_only`` parameters are fixed at start-up (they shape publishers).
    """

    name: str
    default: float | int | str | bool | list
    kind: type
    unit: str
    description: str
    rule: Callable[[object], str | None] | None = None
    read_only: bool = False
    choices: tuple[str, ...] = ()


_NUMBER = re.compile(r"[+-]?(\d[\d_]*\.?[\d_]*|\.\d[\d_]*)([eE][+-]?\d+)?|[+-]?(inf|nan)",
                     re.IGNORECASE)


def as_number(value, name: str = "value"):
    """A number from YAML or text: ``1e6`` and ``2.5E+3`` (which YAML 1.1 reads as strings) too.

    ints and floats are returned unchanged; bools and other text raise ``ConfigError`` naming
    ``name``. Shared by the node parameter files and the scenario loader, so ``kft: 1e6`` means
    the same everywhere.
    """
    if isinstance(value, bool):
        raise ConfigError(f"{name}: expected a number; got {value!r}")
    if isinstance(value, int | float):
        return value
    if isinstance(value, str) and _NUMBER.fullmatch(value.strip()):
        return float(value.strip().replace("_", ""))
    raise ConfigError(f"{name}: expected a number; got {value!r}")


def coerce_value(spec: Spec, value) -> object:
    """Check ``value`` against ``spec``; return it in its canonical type.

    Integers are accepted for float parameters (``-p speed:=2``); everything
    else must have the declared kind.

    Raises
    ------
    ConfigError
        Naming the parameter, the rule and the value, e.g.
        ``"m1 must be finite and > 0 kg; got -1.0"``.
    """
    name = spec.name
    if spec.kind is float:
        if isinstance(value, str) and _NUMBER.fullmatch(value.strip()):
            value = as_number(value, name)  # "1e6" from a YAML 1.1 file
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{name} must be a number ({spec.unit or 'no unit'}); "
                              f"got {value!r}")
        value = float(value)
    elif spec.kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{name} must be an integer; got {value!r}")
    elif spec.kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{name} must be true or false; got {value!r}")
    elif spec.kind is list:
        value = [] if value is None else value
        if isinstance(value, str) or not all(isinstance(v, str) for v in value):
            raise ConfigError(f"{name} must be a list of names; got {value!r}")
        value = [v.strip() for v in value if v.strip()]  # "[]" arrives as [""] from YAML
    elif not isinstance(value, str):
        raise ConfigError(f"{name} must be a string; got {value!r}")
    if spec.choices and value not in spec.choices:
        raise ConfigError(f"{name} must be one of {', '.join(spec.choices)}; got {value!r}")
    if spec.rule is not None:
        problem = spec.rule(value)
        if problem:
            unit = f" {spec.unit}" if spec.unit else ""
            raise ConfigError(f"{name} {problem}{unit}; got {value!r}")
    return value


# Rules shared by the nodes' schemas.
def positive(v):
    return None if math.isfinite(v) and v > 0 else "must be finite and > 0"


def nonnegative(v):
    return None if math.isfinite(v) and v >= 0 else "must be finite and >= 0"


def finite(v):
    return None if math.isfinite(v) else "must be finite"


def probability(v):
    return None if 0 <= v < 1 else "must be in [0, 1)"


def int_nonnegative(v):
    return None if v >= 0 else "must be >= 0"


def int_positive(v):
    return None if v >= 1 else "must be >= 1"


def nonempty(v):
    return None if v.strip() else "must not be empty"


def topic_name(v):
    return None if v.strip() and " " not in v else "must be a non-empty topic name without spaces"


def wants_help(args) -> bool:
    """``-h``/``--help`` among a node's own arguments (before ``--ros-args``)."""
    args = list(args or [])[1:]
    own = args[:args.index("--ros-args")] if "--ros-args" in args else args
    return any(a in ("-h", "--help") for a in own)


def node_help(executable: str, package: str, rows, more: str = "") -> str:
    """Usage text of a node executable: what it is, how to start it, every parameter.

    ``rows`` are ``(name, default, unit, description)``. Printed by ``--help``, which never
    starts the node (no rclpy.init, no DDS).
    """
    lines = [f"usage: ros2 run {package} {executable} [--ros-args -p NAME:=VALUE ... "
             "| --params-file FILE]", ""]
    if more:
        lines += [more, ""]
    lines.append("parameters (SI units; defaults in brackets):")
    w = max((len(r[0]) for r in rows), default=0)
    for name, default, unit, desc in rows:
        lines.append(f"  {name:<{w}}  {desc}" + (f" ({unit})" if unit else "")
                     + f" [{default!r}]")
    return "\n".join(lines)


class Schema:
    """A node's parameter table: lookup by name, defaults, and checking of one value."""

    def __init__(self, node: str, specs):
        self.node = node
        self.specs = list(specs)
        self.by_name = {s.name: s for s in self.specs}

    def defaults(self) -> dict[str, object]:
        """Name -> default value for every parameter (lists copied)."""
        return {s.name: list(s.default) if s.kind is list else s.default for s in self.specs}

    def help_rows(self):
        """``(name, default, unit, description)`` of every parameter, for :func:`node_help`."""
        return [(s.name, s.default, s.unit, s.description) for s in self.specs]

    def coerce(self, name: str, value) -> object:
        """Check one value against its spec; return it in its canonical type."""
        spec = self.by_name.get(name)
        if spec is None:
            raise ConfigError(f"unknown {self.node} parameter {name!r}")
        return coerce_value(spec, value)
