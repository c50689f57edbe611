"""LiDAR frames with noise and dropout, the frame stack and the goal features (SPEC §2)."""
from __future__ import annotations

import jax
import jax.numpy as jnp

from . import rng
from .config import LidarConfig
from .geometry import lidar_scan
from .types import Obstacles


def beam_angles(lidar: LidarConfig) -> jax.Array:
    """Beam i at -fov/2 + i fov/(B-1) from the heading (beam 0 on the right)."""
    return -lidar.fov / 2 + jnp.arange(lidar.beam_count, dtype=jnp.float32) * (lidar.fov / (lidar.beam_count - 1))


def scan(key: jax.Array, pos: jax.Array, yaw: jax.Array, obs: Obstacles, lidar: LidarConfig,
         robot_radius: float) -> jax.Array:
    """Noisy scans (A, B): exact ray casting + clipped Gaussian noise + dropout, in [0, range]."""
    z = lidar_scan(pos, yaw, obs, beam_angles(lidar), lidar.max_range, robot_radius,
                   broad_phase_k=lidar.broad_phase_k)
    if lidar.noise_std > 0:
        n = jnp.clip(lidar.noise_std * rng.normal(key, 1, z.shape), -lidar.noise_clip, lidar.noise_clip)
        z = z + n
    if lidar.dropout > 0:
        z = jnp.where(rng.uniform(key, 2, z.shape) < lidar.dropout, lidar.max_range, z)
    return jnp.clip(z, 0.0, lidar.max_range)


def push_frame(frames: jax.Array, z: jax.Array) -> jax.Array:
    """Append the newest scan (A, B) to the stack (A, F, B), dropping the oldest."""
    return jnp.concatenate([frames[:, 1:], z[:, None]], axis=1)


def fill_frames(z: jax.Array, frames: int) -> jax.Array:
    """A fresh stack: the first scan repeated."""
    return jnp.repeat(z[:, None], frames, axis=1)


def stack_of(history: jax.Array, stride: int) -> jax.Array:
    """The frame stack (..., F, B) of a scan history (..., (F - 1) * stride + 1, B), oldest first:
    every ``stride``-th scan counted back from the newest (the history itself when stride is 1)."""
    return history if stride == 1 else history[..., ::stride, :]


def wrap_angle(a: jax.Array) -> jax.Array:
    """Wrap to (-pi, pi]."""
    w = jnp.arctan2(jnp.sin(a), jnp.cos(a))
    return jnp.where(w <= -jnp.pi, w + 2 * jnp.pi, w)


def goal_features(pos: jax.Array, yaw: jax.Array, goal: jax.Array, goal_clip: float) -> jax.Array:
    """[distance clipped to (0, goal_clip], signed heading to the goal (left +)]: (A, 2)."""
    d = goal - pos
    dist = jnp.linalg.norm(d, axis=-1)
    head = wrap_angle(jnp.arctan2(d[..., 1], d[..., 0]) - yaw)
    return jnp.stack([jnp.clip(dist, 1e-6, goal_clip), head], -1)
