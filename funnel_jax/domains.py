"""Domains of numbers and the one checker of a number against its domain.

A domain is ``(low, high, low_inclusive, high_inclusive)``; None = unbounded. Values must be
finite unless the domain is closed at +inf (an actuator limit of inf = none). Each params class
lists one domain per field in its ``DOMAINS`` class attribute; run settings, sweep and tuning specs
check their numbers with :func:`check` against the same kind of domain.
"""
from __future__ import annotations

import math
import numbers
from typing import Any

POS = (0.0, None, False, False)  # (0, inf)
NONNEG = (0.0, None, True, False)  # [0, inf)
ANY = (None, None, False, False)  # any finite number
POS_OR_INF = (0.0, math.inf, False, True)  # (0, inf]
UNIT = (0.0, 1.0, True, False)  # [0, 1)


class DomainError(ValueError):
    """A value that is not a number, or not in its domain; the message names where it was written."""


def describe(dom) -> str:
    """'(0, inf)', '[0.5, 1)', 'any finite number'."""
    lo, hi, lo_in, hi_in = dom
    if lo is None and hi is None:
        return "any finite number"
    left = "(-inf" if lo is None else ("[" if lo_in else "(") + f"{lo:g}"
    right = "inf)" if hi is None else f"{hi:g}" + ("]" if hi_in else ")")
    return f"{left}, {right}"


def constraint(dom) -> str:
    """The domain as the end of a sentence: '> 0', '≥ 0', 'in (0, 1]' ('' for any finite number)."""
    lo, hi, lo_in, hi_in = dom
    if lo is None and hi is None:
        return ""
    if hi is None or (hi == math.inf and hi_in and lo is not None):
        return ("≥ " if lo_in else "> ") + f"{lo:g}" + (" (inf: none)" if hi == math.inf else "")
    if lo is None:
        return ("≤ " if hi_in else "< ") + f"{hi:g}"
    return "in " + describe(dom)


def is_number(x: Any) -> bool:
    """A real number that is not a boolean (TOML true is not 1)."""
    return isinstance(x, numbers.Real) and not isinstance(x, bool)


def contains(dom, x: float) -> bool:
    """Whether the number ``x`` lies in ``dom`` (inf only where the domain is closed at +inf)."""
    lo, hi, lo_in, hi_in = dom
    if math.isnan(x) or (math.isinf(x) and not (x == math.inf and hi == math.inf and hi_in)):
        return False
    if lo is not None and not (x >= lo if lo_in else x > lo):
        return False
    return hi is None or (x <= hi if hi_in else x < hi)


def check(x: Any, where: str, dom=ANY, *, integer: bool = False, unit: str = "") -> Any:
    """``x`` itself if it is a number (an integer if asked) in ``dom``; else DomainError naming ``where``.

    The messages: '{where} = {x!r}: expected a number' (or 'an integer'), '…: must be finite',
    '…: must be > 0 s' (the domain by :func:`constraint`, then ``unit``).
    """
    if integer:
        if not isinstance(x, numbers.Integral) or isinstance(x, bool):
            raise DomainError(f"{where} = {x!r}: expected an integer")
    elif not is_number(x):
        raise DomainError(f"{where} = {x!r}: expected a number")
    if not contains(dom, float(x)):
        tail = f" {unit}" if unit else ""
        if not math.isfinite(float(x)):
            raise DomainError(f"{where} = {x!r}: must be finite" + (f" and {constraint(dom)}{tail}"
                                                                     if constraint(dom) else ""))
        raise DomainError(f"{where} = {x!r}: must be {constraint(dom)}{tail}")
    return x
