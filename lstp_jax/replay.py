"""The per-agent ring buffer of PhysReplay's local replay (SPEC §6).

Every agent keeps its last ``N = buffer_len`` states: pose, wheel state, measured velocity and
the whole frame stack, so a restore is exact. ``count`` is how many stored states are valid
since the agent's last fresh start (or restore). On a collision at step t the agent is restored
to the state of step ``t - count`` (that is, N steps back once the buffer is full, else the
oldest state since its last fresh start); the restored state then becomes the oldest valid
entry (count = 1), so repeated failures replay the same near-failure state. All selection is
done with ``jnp.where`` masks.

Storage: the pose / wheel / velocity of the state after step k live in slot ``k mod N``; the
frame stacks are not stored whole (F times the memory) but as a ring of single scans of
``N + F - 1`` rows, the row ``k mod (N + F - 1)`` holding the newest frame of step k's stack.
Every write puts the whole current stack into the rows of steps k - F + 1 .. k (after a normal
step this rewrites the same values; after a restore or re-spawn it lays down the new stack), so
the F rows before any valid state always hold exactly its stack, and the ring is long enough
that the oldest valid state's rows are never overwritten. For ``multi-10`` this is 0.16 MB per
agent instead of 0.78 MB.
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
    frames: jax.Array  # (A, H, B) the scan history the frame stack is taken from (H = F at stride 1)


@struct.dataclass
class ReplayBuffer:
    pos: jax.Array  # (A, N, 2) slot k mod N: the state after step k
    yaw: jax.Array  # (A, N)
    wheels: jax.Array  # (A, N, 2)
    vel: jax.Array  # (A, N, 2)
    scans: jax.Array  # (A, N + F - 1, B) row k mod (N + F - 1): the newest frame of step k
    count: jax.Array  # (A,) int32 valid entries since the last fresh start / restore

    @property
    def size(self) -> int:
        """N, the number of states kept."""
        return self.yaw.shape[1]

    @property
    def frames(self) -> int:
        """F, the frame-stack depth."""
        return self.scans.shape[1] - self.yaw.shape[1] + 1


def _rows(step: jax.Array, frames: int, ring: int) -> jax.Array:
    """The scan rows of the F frames of step ``step``'s stack, oldest first: (..., F)."""
    return jnp.mod(step[..., None] - (frames - 1) + jnp.arange(frames), ring)


def init_buffer(snap: Snapshot, size: int) -> ReplayBuffer:
    """A buffer holding ``snap`` as the state of step 0 (count 1)."""
    a, f, b = snap.frames.shape
    slots = lambda x: jnp.zeros((a, size) + x.shape[1:], x.dtype).at[:, 0].set(x)
    ring = size + f - 1
    scans = jnp.zeros((a, ring, b), snap.frames.dtype).at[:, _rows(jnp.zeros((), jnp.int32), f, ring)].set(snap.frames)
    return ReplayBuffer(pos=slots(snap.pos), yaw=slots(snap.yaw), wheels=slots(snap.wheels), vel=slots(snap.vel),
                        scans=scans, count=jnp.ones((a,), jnp.int32))


def write(buf: ReplayBuffer, step: jax.Array, snap: Snapshot, fresh: jax.Array) -> ReplayBuffer:
    """Store the state after ``step``; ``fresh`` (A,) restarts the count (restore / re-spawn)."""
    slot = jnp.mod(step, buf.size)
    put = lambda d, x: jax.lax.dynamic_update_index_in_dim(d, x, slot, axis=1)
    rows = _rows(step, buf.frames, buf.scans.shape[1])
    count = jnp.where(fresh, 1, jnp.minimum(buf.count + 1, buf.size)).astype(jnp.int32)
    return ReplayBuffer(pos=put(buf.pos, snap.pos), yaw=put(buf.yaw, snap.yaw), wheels=put(buf.wheels, snap.wheels),
                        vel=put(buf.vel, snap.vel), scans=buf.scans.at[:, rows].set(snap.frames), count=count)


def restore_target(buf: ReplayBuffer, step: jax.Array) -> Snapshot:
    """For every agent, the stored state ``count`` steps before ``step`` (before writing ``step``)."""
    target = step - buf.count  # (A,)
    slot = jnp.mod(target, buf.size)
    rows = _rows(target, buf.frames, buf.scans.shape[1])  # (A, F)
    take = lambda d: jnp.take_along_axis(d, slot.reshape((-1, 1) + (1,) * (d.ndim - 2)), axis=1)[:, 0]
    frames = jnp.take_along_axis(buf.scans, rows[:, :, None], axis=1)
    return Snapshot(pos=take(buf.pos), yaw=take(buf.yaw), wheels=take(buf.wheels), vel=take(buf.vel), frames=frames)

