"""The per-agent ring buffer of PhysReplay's local replay (SPEC §6).

Every agent keeps its last ``N = buffer_len`` states (pose, wheel state, measured velocity and
the whole frame stack, so a restore is exact). Slot ``k mod N`` holds the state after step k;
``count`` is how many stored states are valid since the agent's last fresh start (or restore).
On a collision at step t the agent is restored to the state of step ``t - count`` (that is, N
steps back once the buffer is full, else the oldest state since its last fresh start); the
restored state then becomes the oldest valid entry (count = 1), so repeated failures replay the
same near-failure state. All selection is done with ``jnp.where`` masks.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Snapshot:
    """What a restore puts back: one entry per agent."""

    pos: jax.Array  # (A, 2)
    yaw: jax.Array  # (A,)
    wheels: jax.Array  # (A, 2) commanded rim speeds
    vel: jax.Array  # (A, 2) measured (v, w)
    frames: jax.Array  # (A, F, B)


@struct.dataclass
class ReplayBuffer:
    data: Snapshot  # every leaf with a slot axis after the agent axis: (A, N, ...)
    count: jax.Array  # (A,) int32 valid entries since the last fresh start / restore

    @property
    def size(self) -> int:
        return self.data.yaw.shape[1]


def init_buffer(snap: Snapshot, size: int) -> ReplayBuffer:
    """A buffer holding ``snap`` in slot 0 (count 1) and zeros elsewhere."""
    data = jax.tree.map(lambda x: jnp.zeros((x.shape[0], size) + x.shape[1:], x.dtype).at[:, 0].set(x), snap)
    return ReplayBuffer(data=data, count=jnp.ones((snap.yaw.shape[0],), jnp.int32))


def write(buf: ReplayBuffer, step: jax.Array, snap: Snapshot, fresh: jax.Array) -> ReplayBuffer:
    """Store the state after ``step`` in slot ``step mod N``; ``fresh`` (A,) restarts the count."""
    slot = jnp.mod(step, buf.size)
    data = jax.tree.map(lambda d, x: jax.lax.dynamic_update_index_in_dim(d, x, slot, axis=1), buf.data, snap)
    count = jnp.where(fresh, 1, jnp.minimum(buf.count + 1, buf.size)).astype(jnp.int32)
    return ReplayBuffer(data=data, count=count)


def restore_target(buf: ReplayBuffer, step: jax.Array) -> Snapshot:
    """For every agent, the stored state ``count`` steps before ``step`` (before writing ``step``)."""
    slot = jnp.mod(step - buf.count, buf.size)  # (A,)
    return jax.tree.map(lambda d: jax.vmap(lambda row, s: row[s])(d, slot), buf.data)


def select(mask: jax.Array, a: Snapshot, b: Snapshot) -> Snapshot:
    """Per agent: ``a`` where mask else ``b``."""
    return jax.tree.map(lambda x, y: jnp.where(mask.reshape(mask.shape + (1,) * (x.ndim - 1)), x, y), a, b)
