"""Policy options: each policy declares one dataclass, ``--opt key=value`` strings are parsed
against it, and the dataclass validates the values it is built with.

An unknown key, a value of the wrong type, a non-finite number or an out-of-range value is
an :class:`~offbench.errors.InvalidInputError` naming the option and how to fix it, raised
before any environment step is taken.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

from offbench.errors import InvalidInputError, did_you_mean


class PolicyOptions:
    """Base of the options dataclasses; subclasses validate in ``__post_init__``."""

    @classmethod
    def known(cls) -> dict[str, Any]:
        """Option name -> default (whose type is the option's type)."""
        return {f.name: f.default for f in dataclasses.fields(cls)}

    @classmethod
    def resolve(cls, env_id: str, given: dict[str, Any]) -> PolicyOptions:
        """The options for ``env_id`` with the user's typed values applied."""
        return cls(**given)


@dataclasses.dataclass
class NoOptions(PolicyOptions):
    """A policy without options (``random``)."""


def takes(options: type[PolicyOptions]) -> Callable[[Callable], Callable]:
    """Mark a collect policy function with the options dataclass it is called with."""

    def mark(fn: Callable) -> Callable:
        fn.options = options
        return fn

    return mark


def options_of(fn: Callable) -> type[PolicyOptions]:
    return getattr(fn, "options", NoOptions)


def parse_options(policy: str, cls: type[PolicyOptions], raw: dict[str, Any]) -> dict[str, Any]:
    """``{key: text}`` from ``--opt`` -> typed values; unknown keys and bad values are refused."""
    known = cls.known()
    out: dict[str, Any] = {}
    for key, value in raw.items():
        if key not in known:
            listed = ", ".join(sorted(known)) or "none"
            raise InvalidInputError(
                f"unknown option '{key}' for policy {policy}.{did_you_mean(key, known)} "
                f"Options: {listed}"
            )
        out[key] = value if not isinstance(value, str) else _parse(key, value, known[key])
    return out


def _parse(key: str, text: str, default: Any) -> Any:
    text = text.strip()
    if isinstance(default, bool):
        low = text.lower()
        if low in ("1", "true", "yes", "on", "0", "false", "no", "off"):
            return low in ("1", "true", "yes", "on")
        raise InvalidInputError(f"--opt {key}={text}: expected true or false")
    if isinstance(default, int):
        try:
            number = float(text)
        except ValueError:
            number = math.nan
        # '1e5' is a fine way to write 100000; '2.5' is not a count.
        if not math.isfinite(number) or number != int(number):
            raise InvalidInputError(f"--opt {key}={text}: expected an integer like {default}")
        return int(number)
    if isinstance(default, float):
        try:
            number = float(text)
        except ValueError:
            number = math.nan
        if not math.isfinite(number):
            raise InvalidInputError(f"--opt {key}={text}: expected a finite number like {default}")
        return number
    return text


def require_range(name: str, value: Any, low: float, high: float, *, open_low: bool = False
                  ) -> None:
    """Refuse ``value`` outside ``[low, high]`` (``(low, high]`` with ``open_low``)."""
    ok = isinstance(value, int | float) and math.isfinite(value)
    ok = ok and (value > low if open_low else value >= low) and value <= high
    if not ok:
        bracket = "(" if open_low else "["
        raise InvalidInputError(
            f"option {name}={value!r} is out of range: use a value in {bracket}{low:g}, {high:g}]"
        )
