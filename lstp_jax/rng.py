"""Cheap counter-based random numbers for the simulator's per-step noise.

``jax.random``'s threefry costs a ``while`` loop of ~20 rounds per call on XLA:CPU; a step of
``multi-10`` draws slip, lateral slip and 130-beam scan noise for every agent, and those draws
were ~25 % of the step. Here a JAX PRNG key (raw ``uint32[2]`` or a typed key) is hashed into a
32-bit seed, and every number is an integer hash (``lowbias32``, Chris Wellons' 2-multiply
finaliser) of its position in the array mixed with the seed and a stream id: element-wise
integer ops that fuse into their consumers.

The numbers are deterministic for a key, independent across streams and positions for any
practical purpose (sensor and actuator noise, uniform picks), not cryptographic. Policy
sampling, PPO and scene generation keep using ``jax.random``.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

_GOLDEN = np.uint32(0x9E3779B9)


def _hash(x: jax.Array) -> jax.Array:
    """lowbias32: a bijective uint32 -> uint32 mixer."""
    x = x ^ (x >> 16)
    x = x * np.uint32(0x7FEB352D)
    x = x ^ (x >> 15)
    x = x * np.uint32(0x846CA68B)
    return x ^ (x >> 16)


def seed(key: jax.Array, stream: int = 0) -> jax.Array:
    """A uint32 seed (key.shape[:-1]) from a JAX key and a stream id."""
    if jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    key = key.astype(jnp.uint32)
    mix = np.uint32((stream * 0x9E3779B9) & 0xFFFFFFFF)
    s = _hash(key[..., 0] ^ _hash(key[..., 1] + mix))
    return _hash(s + np.uint32(stream))


def bits(key: jax.Array, stream: int, shape: tuple[int, ...]) -> jax.Array:
    """uint32 random bits of ``shape`` for one (unbatched) key."""
    n = int(np.prod(shape)) if shape else 1
    idx = lax.iota(jnp.uint32, n).reshape(shape)
    return _hash(idx * _GOLDEN + seed(key, stream))


_BELOW_ONE = np.float32(1.0 - 2.0 ** -24)  # the largest float32 < 1


def unit_from_bits(b: jax.Array) -> jax.Array:
    """uint32 bits -> float32 in the open interval (0, 1): the top 24 bits, centred in their cell.

    The cell centre of the top cell, 1 - 2**-25, is not a float32 and rounds to 1.0 (then
    ``normal`` gave erfinv(1) = inf, once in 2**24 draws: the unclipped lateral slip turned a
    robot's position into -inf in a long training run); it is capped at the largest float32
    below 1. Every other value is unchanged by the cap.
    """
    u = (b >> 8).astype(jnp.float32) * np.float32(2.0 ** -24) + np.float32(2.0 ** -25)
    return jnp.minimum(u, _BELOW_ONE)


def uniform(key: jax.Array, stream: int, shape: tuple[int, ...], minval=0.0, maxval=1.0) -> jax.Array:
    """Uniform float32 in (minval, maxval) (the unit draw is in the open interval (0, 1); the
    affine map to (minval, maxval) can round to an end of a wide range)."""
    return minval + (maxval - minval) * unit_from_bits(bits(key, stream, shape))


def normal_from_unit(u: jax.Array) -> jax.Array:
    """Standard normal quantile of ``u`` in (0, 1): sqrt(2) erfinv(2u - 1)."""
    return np.float32(np.sqrt(2.0)) * jax.scipy.special.erfinv(2.0 * u - 1.0)


def normal(key: jax.Array, stream: int, shape: tuple[int, ...]) -> jax.Array:
    """Standard normal float32 (inverse-CDF of ``uniform``; always finite, |x| < 5.4)."""
    return normal_from_unit(uniform(key, stream, shape))


def split(key: jax.Array, num: int) -> jax.Array:
    """``num`` raw keys (num, 2) derived from ``key`` (cheap, for the per-step streams)."""
    return jnp.stack([seed(key, 1000 + i) for i in range(2 * num)]).reshape(num, 2)
