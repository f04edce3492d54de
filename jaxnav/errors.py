"""The base of every error jaxnav raises on purpose (catch ``JaxnavError`` for a clean one-line report), and
the host-side argument checks that raise it, naming the argument."""

from __future__ import annotations

import difflib
import math
from typing import Callable

import jax
import numpy as np


class JaxnavError(ValueError):
    """A problem with the user's input, files or run, explained in its message (no traceback needed).

    A ``ValueError``, so code written against the plain errors jaxnav raised before keeps catching them.
    """


def did_you_mean(name, choices) -> str:
    """'' or "; did you mean 'x'?" for the choice closest to ``name`` (for messages that refuse a name)."""
    close = difflib.get_close_matches(str(name), [str(c) for c in choices], n=1, cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else ""


def is_number(value, kinds: str = "iuf") -> bool:
    """Whether ``value`` is one concrete number of numpy kinds ``kinds`` ('iu': integers, 'iuf': reals): a
    Python or numpy number or a 0-d host or device array. Bools and strings are not numbers here; a traced
    value is refused with a JaxnavError, as checks run on the host, before jit or vmap."""
    if value is None or isinstance(value, (bool, np.bool_, str, bytes)):
        return False
    if isinstance(value, jax.core.Tracer):
        raise JaxnavError(f"a traced value ({value}) cannot be checked: build and validate on the host, "
                          "before jit or vmap")
    try:
        array = np.asarray(value)
    except (TypeError, ValueError):
        return False
    return array.ndim == 0 and array.dtype.kind in kinds


def integer(name: str, value, low: int | None = None, high: int | None = None,
            error: Callable[[str], Exception] = JaxnavError) -> int:
    """``value`` as an int, or ``error`` naming ``name`` unless it is an integer in [low, high]."""
    if not is_number(value, "iu"):
        raise error(f"{name} must be an integer, got {value!r} ({type(value).__name__})")
    number = int(value)
    if (low is not None and number < low) or (high is not None and number > high):
        bound = f">= {low}" if high is None else f"<= {high}" if low is None else f"in [{low}, {high}]"
        raise error(f"{name} must be an integer {bound}, got {number}")
    return number


def real(name: str, value, low: float, closed: bool = False, allow_none: bool = False,
         error: Callable[[str], Exception] = JaxnavError) -> float | None:
    """``value`` as a float (None passes when ``allow_none``), or ``error`` naming ``name`` unless it is a finite
    number above ``low`` (at or above it when ``closed``)."""
    if value is None and allow_none:
        return None
    if not is_number(value, "iuf"):
        raise error(f"{name} must be a number, got {value!r} ({type(value).__name__})")
    number = float(value)
    if not math.isfinite(number) or (number < low if closed else number <= low):
        raise error(f"{name} must be a finite number {'>=' if closed else '>'} {low:g}, got {value!r}")
    return number


def flag(name: str, value, error: Callable[[str], Exception] = JaxnavError) -> bool:
    """``value`` as a bool, or ``error`` naming ``name`` unless it is True or False."""
    if not isinstance(value, (bool, np.bool_)):
        raise error(f"{name} must be True or False, got {value!r} ({type(value).__name__})")
    return bool(value)


def choice(name: str, value, choices, error: Callable[[str], Exception] = JaxnavError) -> str:
    """``value`` if it is one of the names ``choices``, else ``error`` naming ``name`` and the choices."""
    if not isinstance(value, str) or value not in choices:
        hint = did_you_mean(value, choices) if isinstance(value, str) else ""
        raise error(f"{name} must be one of {', '.join(map(repr, choices))}, got {value!r}{hint}")
    return value


__all__ = ["JaxnavError", "did_you_mean", "is_number", "integer", "real", "flag", "choice"]
