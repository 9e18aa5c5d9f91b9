"""Memory budget: refuse a request before allocating what it would need.

Every tool sizes its arrays from the data (samples x channels x batch), never from a time span
alone; before a large allocation it asks :func:`require` whether the request fits the budget.
A request over the budget is refused with a message that names what needed the memory, how much,
and how to change the budget, before any work is done.

The budget is ``HALFCAR_MEMORY_BUDGET`` (bytes, or with a unit: ``512MB``, ``2GiB``), default
2 GiB: under half of a small laptop's memory, and an order of magnitude above what a 10-minute
400 Hz drive needs.
"""

from __future__ import annotations

import os
import re

DEFAULT_BUDGET = 2 * 1024**3
ENV = "HALFCAR_MEMORY_BUDGET"

_UNITS = {"": 1, "b": 1, "kb": 1e3, "mb": 1e6, "gb": 1e9, "kib": 1024, "mib": 1024**2,
          "gib": 1024**3}


class BudgetError(ValueError):
    """A request that would need more memory (or runs) than the stated budget."""


def parse_size(text) -> int:
    """Bytes from ``1e9``, ``512MB``, ``2GiB`` (case-insensitive)."""
    m = re.fullmatch(r"\s*([0-9.eE+]+)\s*([a-zA-Z]*)\s*", str(text))
    unit = m.group(2).lower() if m else None
    if m is None or unit not in _UNITS:
        raise BudgetError(f"{ENV}: expected bytes such as 2GiB or 512MB, got {text!r}")
    try:
        value = float(m.group(1)) * _UNITS[unit]
    except ValueError:
        raise BudgetError(f"{ENV}: expected bytes such as 2GiB or 512MB, got {text!r}") from None
    if not value > 0:
        raise BudgetError(f"{ENV}: must be positive, got {text!r}")
    return int(value)


def memory_budget() -> int:
    """The budget in force, in bytes."""
    text = os.environ.get(ENV)
    return DEFAULT_BUDGET if text in (None, "") else parse_size(text)


def format_bytes(n: float) -> str:
    for unit, size in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if abs(n) >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n:.0f} B"


def array_bytes(*shape, itemsize: int = 8) -> int:
    """Bytes of a float64 array of this shape (no allocation)."""
    n = itemsize
    for s in shape:
        n *= max(int(s), 0)
    return n


def require(nbytes: float, what: str, *, budget: int | None = None) -> None:
    """Raise :class:`BudgetError` if ``nbytes`` exceeds the budget.

    Parameters
    ----------
    nbytes : float
        Estimated peak bytes of the request.
    what : str
        What needs it, in the user's words (``"simulate: 1e7 s at 1000 Hz"``).
    budget : int, optional
        Bytes; default :func:`memory_budget`.
    """
    limit = memory_budget() if budget is None else int(budget)
    if not nbytes <= limit:  # also catches NaN
        raise BudgetError(
            f"{what} would need about {format_bytes(nbytes)}, over the memory budget of "
            f"{format_bytes(limit)}; ask for less (shorter span, lower rate, fewer runs) "
            f"or raise {ENV}")
