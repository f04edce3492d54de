"""On-device circular replay buffer, one per run, sampled uniformly over the filled entries."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct


@struct.dataclass
class Transition:
    """One environment transition; ``terminal`` is 1 only for true terminations (no bootstrap)."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminal: jax.Array


@struct.dataclass
class ReplayBuffer:
    """Fixed-capacity ring of transitions with the next write position and the number filled."""

    data: Transition  # leaves have a leading capacity axis
    position: jax.Array  # () int32
    size: jax.Array  # () int32

    @property
    def capacity(self) -> int:
        """Number of slots."""
        return int(self.data.reward.shape[-1])


def buffer_init(capacity: int, obs_size: int, action_size: int) -> ReplayBuffer:
    """Empty buffer of ``capacity`` transitions."""
    data = Transition(
        obs=jnp.zeros((capacity, obs_size), jnp.float32),
        action=jnp.zeros((capacity, action_size), jnp.float32),
        reward=jnp.zeros((capacity,), jnp.float32),
        next_obs=jnp.zeros((capacity, obs_size), jnp.float32),
        terminal=jnp.zeros((capacity,), jnp.float32),
    )
    return ReplayBuffer(data=data, position=jnp.zeros((), jnp.int32), size=jnp.zeros((), jnp.int32))


def buffer_from(transitions: Transition, valid, capacity: int | None = None) -> ReplayBuffer:
    """A buffer holding the ``valid`` rows of ``transitions`` (leading axis: rows), zero-padded to ``capacity``
    (default: the valid count), for fixed data such as demonstrations, sampled but never written. Host-side:
    the capacity is a shape."""
    keep = np.flatnonzero(np.asarray(valid))
    capacity = keep.size if capacity is None else capacity
    if not 1 <= keep.size <= capacity:
        raise ValueError(f"buffer_from needs 1 to {capacity} valid transitions, got {keep.size}")

    def column(values):
        rows = np.asarray(values, np.float32)[keep]
        return jnp.asarray(np.concatenate([rows, np.zeros((capacity - keep.size,) + rows.shape[1:], np.float32)]))

    return ReplayBuffer(data=jax.tree_util.tree_map(column, transitions), position=jnp.zeros((), jnp.int32),
                        size=jnp.asarray(keep.size, jnp.int32))


def buffer_add(buffer: ReplayBuffer, transition: Transition, write=True) -> ReplayBuffer:
    """Write one transition at the ring position when ``write`` (a traced bool); otherwise leave it as is.

    The unwritten case rewrites the slot's old contents, so masking costs one row, not the buffer.
    """
    pos = buffer.position
    capacity = buffer.data.reward.shape[0]

    def put(column, value):
        old = jax.lax.dynamic_index_in_dim(column, pos, axis=0, keepdims=False)
        return jax.lax.dynamic_update_index_in_dim(column, jnp.where(write, value, old), pos, axis=0)

    data = jax.tree_util.tree_map(put, buffer.data, transition)
    step = jnp.asarray(write, jnp.int32)
    return ReplayBuffer(data=data, position=(pos + step) % capacity,
                        size=jnp.minimum(buffer.size + step, capacity))


def buffer_sample(buffer: ReplayBuffer, key: jax.Array, batch_size: int) -> Transition:
    """``batch_size`` transitions drawn uniformly (with replacement) from the filled entries."""
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    return jax.tree_util.tree_map(lambda column: jnp.take(column, idx, axis=0), buffer.data)


def buffer_add_sample(buffer: ReplayBuffer, transition: Transition, write, key: jax.Array,
                      batch_size: int) -> tuple[ReplayBuffer, Transition]:
    """``buffer_add`` then ``buffer_sample`` in one pass, with the same result.

    The minibatch is gathered from the buffer *before* the write (with the slot being written patched
    in), so the in-place write comes after every read of the old buffer and XLA need not copy it: at
    one run, add-then-gather made XLA copy whole columns every step.
    """
    write = jnp.asarray(write)
    pos = buffer.position
    capacity = buffer.data.reward.shape[0]
    step = write.astype(jnp.int32)
    size = jnp.minimum(buffer.size + step, capacity)
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(size, 1))
    rows = jnp.concatenate([idx, pos[None]])
    fresh = (idx == pos) & write  # sampled the slot written this step

    columns, batch = [], []
    for column, value in zip(jax.tree_util.tree_leaves(buffer.data), jax.tree_util.tree_leaves(transition)):
        got = jnp.take(column, rows, axis=0)
        columns.append(jax.lax.dynamic_update_index_in_dim(column, jnp.where(write, value, got[-1]), pos, axis=0))
        batch.append(jnp.where(fresh.reshape((-1,) + (1,) * jnp.ndim(value)), value, got[:-1]))
    treedef = jax.tree_util.tree_structure(buffer.data)
    new_buffer = ReplayBuffer(data=jax.tree_util.tree_unflatten(treedef, columns), position=(pos + step) % capacity,
                              size=size)
    return new_buffer, jax.tree_util.tree_unflatten(treedef, batch)
