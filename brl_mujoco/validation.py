"""Argument checks shared across the package, so every bad count or weight is refused in the same words."""

from __future__ import annotations

import numbers
from typing import Any

__all__ = ["check_integer", "check_number", "is_integer"]


def is_integer(value: Any, minimum: int | None = None) -> bool:
    """Whether `value` is an integer (Python or NumPy, not a bool), of at least `minimum` if given."""
    integral = isinstance(value, numbers.Integral) and not isinstance(value, bool)
    return integral and (minimum is None or value >= minimum)


def check_integer(value: Any, name: str, minimum: int = 1, *, context: str = "", note: str = "") -> int:
    """`value` as an int, or a ValueError naming `name`, the rule and the value given.

    Args:
        value: the argument to check.
        name: its name in the message.
        minimum: the smallest allowed value.
        context: a prefix naming where it was passed (``"collect_episodes: "``).
        note: said in brackets after the rule: what the number counts (``"episodes; 0: off"``)
            or what else is allowed (``"or None"``).
    """
    if not is_integer(value, minimum):
        rule = f"an integer >= {minimum}" + (f" ({note})" if note else "")
        raise ValueError(f"{context}{name} must be {rule}, got {value!r}")
    return int(value)


def check_number(value: Any, name: str, minimum: float = 0.0, *, context: str = "") -> float:
    """`value` as a float (a real number, not a bool, at least `minimum`), or a ValueError like `check_integer`'s."""
    if isinstance(value, bool) or not (isinstance(value, numbers.Real) and value >= minimum):
        raise ValueError(f"{context}{name} must be a number >= {minimum:g}, got {value!r}")
    return float(value)
