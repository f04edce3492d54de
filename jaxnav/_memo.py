"""Memoised builders of jitted programs: the same (hashable) arguments give the same function object, so
``jax.jit``'s own cache finds the trace a previous call made instead of tracing again."""

from __future__ import annotations

import functools


def memoised(builder):
    """``builder`` memoised on its positional arguments (up to 64 distinct ones kept); arguments that cannot
    be hashed build afresh, as an unmemoised call would."""
    cached = functools.lru_cache(maxsize=64)(builder)

    @functools.wraps(builder)
    def get(*args):
        """The built object for ``args``: the kept one when these arguments were seen before."""
        try:
            hash(args)
        except TypeError:
            return builder(*args)
        return cached(*args)

    get.cache_clear = cached.cache_clear
    return get
