"""The base of every error jaxnav raises on purpose (catch ``JaxnavError`` for a clean one-line report), and
the host-side argument checks that raise it, naming the argument."""

from __future__ import annotations

import difflib
import math
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np


class JaxnavError(ValueError):
    """A problem with the user's input, files or run, explained in its message (no traceback needed).

    A ``ValueError``, so code written against the plain errors jaxnav raised before keeps catching them.
    """


def one_line(err) -> str:
    """An exception's message (or any text) on one line, as the command lines print a refusal."""
    return " ".join(str(err).split())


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


def key_problem(key) -> str | None:
    """Why ``key`` is not one PRNG key (a typed key or a raw uint32 (2,) array), or None; reads only the
    static shape and dtype, so a traced key (under jit or vmap) is checked too."""
    shape, dtype = getattr(key, "shape", None), getattr(key, "dtype", None)
    expected = "key must be a jax PRNG key (jax.random.key(0) or jax.random.PRNGKey(0)), got"
    if shape is None or dtype is None:
        return f"{expected} {key!r}"
    if jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key):
        if tuple(shape) == ():
            return None
        return f"key must be one PRNG key, got a batch of shape {tuple(shape)} (vmap over the keys)"
    if dtype == jnp.uint32 and tuple(shape) == (2,):
        return None
    return f"{expected} {dtype} of shape {tuple(shape)}"


def check_key(key, error: Callable[[str], Exception] = JaxnavError) -> None:
    """``error`` unless ``key`` is one PRNG key (``key_problem``); jit- and vmap-safe."""
    problem = key_problem(key)
    if problem:
        raise error(problem)


def numbers(name: str, value, rule: str, error: Callable[[str], Exception] = JaxnavError) -> jax.Array:
    """``value`` as a float32 array, or ``error`` "<name> must be <rule>, got ..." unless it holds real numbers
    (or bools): not text, None, objects or complex numbers. Traced values pass, alone or in a list (only the
    static dtype is read), so this runs inside jit; the caller checks the shape, which is static too."""
    refusal = f"{name} must be {rule}, got {_short(value)} ({type(value).__name__})"
    if value is None or isinstance(value, (str, bytes, dict)) or _holds_text(value):
        raise error(refusal)
    try:
        array = jnp.asarray(value)
    except (TypeError, ValueError):  # text in a list, objects, ragged nesting
        raise error(refusal) from None
    if not any(jnp.issubdtype(array.dtype, kind) for kind in (jnp.floating, jnp.integer, jnp.bool_)):
        raise error(refusal)
    return array.astype(jnp.float32)


def _holds_text(value) -> bool:
    """Whether a (nested) list or tuple holds text or None, which jnp.asarray would take for a dtype name."""
    return isinstance(value, (list, tuple)) and any(
        item is None or isinstance(item, (str, bytes)) or _holds_text(item) for item in value)


def _short(value, most: int = 60) -> str:
    """``repr(value)``, cut to ``most`` characters (a refused array can be long)."""
    text = repr(value)
    return text if len(text) <= most else text[: most - 3] + "..."


__all__ = ["JaxnavError", "one_line", "did_you_mean", "is_number", "integer", "real", "flag", "choice", "key_problem",
           "check_key", "numbers"]
