"""Checks of single values a user gives (command-line flags, function arguments).

Each returns the value (as ``float`` or ``int``) or raises :class:`InputError`
saying what was given, where, and what is allowed.  NaN and infinity are
refused wherever a finite number is meant; counts have upper bounds.
"""

from __future__ import annotations

import math
import os
from typing import Any

from massol.errors import MassolError


class InputError(MassolError):
    """A value given on the command line or to a public function is not allowed."""


def finite(value: Any, name: str, lo: float | None = None, hi: float | None = None,
           lo_open: bool = False, hi_open: bool = False) -> float:
    """``value`` as a finite float in ``[lo, hi]`` (``lo_open``/``hi_open``: excluded ends)."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(x):
        raise InputError(f"{name} must be a finite number, got {value!r}")
    if lo is not None and (x < lo or (lo_open and x == lo)) or hi is not None and (x > hi or (hi_open and x == hi)):
        left = "(" if lo_open else "["
        right = ")" if hi_open else "]"
        raise InputError(f"{name} must be in {left}{'-inf' if lo is None else f'{lo:g}'}, "
                         f"{'inf' if hi is None else f'{hi:g}'}{right}, got {value!r}")
    return x


def count(value: Any, name: str, lo: int = 1, hi: int | None = None) -> int:
    """``value`` as an integer in ``[lo, hi]``."""
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    if isinstance(value, str):
        try:
            value = int(value.strip())
        except ValueError:
            pass
    if isinstance(value, bool) or not isinstance(value, int):
        raise InputError(f"{name} must be an integer, got {value!r}")
    n = int(value)
    if n < lo or (hi is not None and n > hi):
        raise InputError(f"{name} must be an integer in [{lo}, {hi if hi is not None else 'inf'}], got {value!r}")
    return n


def machine_memory_bytes() -> int:
    """Physical memory of this machine in bytes (``os.sysconf``); 0 when unknown."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return 0


def memory_limit_bytes(fraction: float = 0.8) -> int:
    """The most memory one massol run may plan to use: ``fraction`` of the machine's
    physical memory, or ``MASSOL_MEMORY_LIMIT_GB`` (GB) when set; 0 = unknown."""
    env = os.environ.get("MASSOL_MEMORY_LIMIT_GB", "").strip()
    if env:
        try:
            gb = float(env)
        except ValueError:
            raise InputError(f"MASSOL_MEMORY_LIMIT_GB must be a number of gigabytes, got {env!r}") from None
        if math.isfinite(gb) and gb > 0:
            return int(gb * 1e9)
    return int(machine_memory_bytes() * fraction)


def check_memory(estimate_bytes: float, what: str) -> None:
    """Refuse work whose estimated memory does not fit (:func:`memory_limit_bytes`)."""
    limit = memory_limit_bytes()
    if limit and estimate_bytes > limit:
        source = ("MASSOL_MEMORY_LIMIT_GB" if os.environ.get("MASSOL_MEMORY_LIMIT_GB", "").strip()
                  else "80 % of its memory; set MASSOL_MEMORY_LIMIT_GB to change it")
        raise InputError(f"{what} needs about {estimate_bytes / 1e9:.2g} GB of memory, more than the "
                         f"{limit / 1e9:.2g} GB allowed on this machine ({source}); "
                         "use a smaller grid, fewer agents, runs or steps")
