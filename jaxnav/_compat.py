"""Keep brax's trainers running on new jax releases.

jax 0.10 removed the public ``jax.device_put_replicated`` / ``jax.device_put_sharded``, which brax 0.14's
training code (``brax.training.agents.*.train``, ``brax.training.pmap``) still calls. jax keeps the
implementations in ``jax._src.api``; we re-expose them under their old names only where they are
missing, so nothing changes on jax versions that still have them.
"""

from __future__ import annotations

import jax


def ensure_brax_compat() -> list[str]:
    """Restore the jax functions brax's trainers need if this jax lacks them; returns the names restored."""
    from jax._src import api

    restored = []
    for name in ("device_put_replicated", "device_put_sharded"):
        if not hasattr(jax, name) and hasattr(api, name):
            setattr(jax, name, getattr(api, name))
            restored.append(name)
    return restored
