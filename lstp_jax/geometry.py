"""Analytic ray casting and clearance against obstacle footprints and robot disks.

Pure array functions, vectorised over rays x primitives (no Python loops over traced values,
no ``lax.cond``). Every footprint is a rotated rectangle of half-extents (hx, hy) swept by a
disk of radius r (see ``lstp_jax.types``), with ``r == 0 or hy == 0``. Such a footprint is
exactly the union of

* the rectangle of half-extents (hx, hy + r)     (skipped when hx == 0 and r > 0: a disk), and
* the two disks of radius r centred at (+-hx, 0)  (skipped when r == 0: a plain box),

so a ray's first hit is the minimum over one slab test and two ray-circle tests.
A ray whose origin lies inside a footprint reads 0 (it is blocked at once).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from .types import Obstacles

_BIG = 1e9


def _rot_inv(yaw: jax.Array, v: jax.Array) -> jax.Array:
    """Rotate vectors ``v`` (..., 2) by -yaw (world -> local), yaw broadcast against v[..., 0]."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.stack([c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1]], axis=-1)


def footprint_sdf(points: jax.Array, obs: Obstacles) -> jax.Array:
    """Signed distance from ``points`` (..., 2) to every footprint: (..., M); < 0 inside.

    Padding obstacles (valid == False) read +_BIG.
    """
    d = points[..., None, :] - obs.pos  # (..., M, 2)
    q = jnp.abs(_rot_inv(obs.yaw, d)) - obs.half
    outside = jnp.linalg.norm(jnp.maximum(q, 0.0), axis=-1)
    inside = jnp.minimum(jnp.max(q, axis=-1), 0.0)
    sdf = outside + inside - obs.radius
    return jnp.where(obs.valid, sdf, _BIG)


def nearest_point(points: jax.Array, obs: Obstacles) -> jax.Array:
    """Closest point of every footprint's boundary region to ``points`` (..., 2): (..., M, 2).

    For a point outside a footprint this is the closest boundary point (used by NH-ORCA and
    tests); for a point inside it is the point itself.
    """
    d = points[..., None, :] - obs.pos
    ql = _rot_inv(obs.yaw, d)
    core = jnp.clip(ql, -obs.half, obs.half)  # closest point on the rectangle core
    off = ql - core
    n = jnp.linalg.norm(off, axis=-1, keepdims=True)
    surf = core + off * jnp.minimum(1.0, obs.radius[..., None] / jnp.maximum(n, 1e-12))
    surf = jnp.where(n > obs.radius[..., None], surf, ql)
    c, s = jnp.cos(obs.yaw), jnp.sin(obs.yaw)
    world = jnp.stack([c * surf[..., 0] - s * surf[..., 1], s * surf[..., 0] + c * surf[..., 1]], -1)
    return world + obs.pos


def _ray_circle(o: jax.Array, u: jax.Array, c: jax.Array, r: jax.Array) -> jax.Array:
    """Distance along unit rays (o, u) to circles (c, r); _BIG if missed; 0 if o is inside."""
    oc = o - c
    b = jnp.sum(oc * u, axis=-1)
    cc = jnp.sum(oc * oc, axis=-1) - r * r
    disc = b * b - cc
    t = -b - jnp.sqrt(jnp.maximum(disc, 0.0))
    hit = (disc >= 0.0) & (t >= 0.0)
    inside = cc < 0.0
    return jnp.where(inside, 0.0, jnp.where(hit, t, _BIG))


def _cast(ox, oy, cb, sb, obs: Obstacles) -> jax.Array:
    """Fused first-hit kernel: rays from (ox, oy) at angles with cos/sin (cb, sb) against
    footprints ``obs`` whose leaves broadcast against the ray arrays along the last axis.

    All inputs broadcast to (..., R, M) and the result is reduced over M: (..., R). Written with
    separate x/y arrays (no trailing axis of size 2) so XLA fuses it into one loop.
    """
    cx, cy = obs.pos[..., 0], obs.pos[..., 1]
    cm, sm = jnp.cos(obs.yaw), jnp.sin(obs.yaw)
    hx, hy, r = obs.half[..., 0], obs.half[..., 1], obs.radius
    dx, dy = ox - cx, oy - cy
    lx = cm * dx + sm * dy  # ray origin in the footprint frame
    ly = -sm * dx + cm * dy
    ux = cb * cm + sb * sm  # ray direction in the footprint frame
    uy = sb * cm - cb * sm
    # rectangle of half-extents (hx, hy + r): slab test
    bx, by = hx, hy + r
    ix = 1.0 / jnp.where(jnp.abs(ux) < 1e-12, 1e-12, ux)
    iy = 1.0 / jnp.where(jnp.abs(uy) < 1e-12, 1e-12, uy)
    t1x, t2x = (-bx - lx) * ix, (bx - lx) * ix
    t1y, t2y = (-by - ly) * iy, (by - ly) * iy
    tmin = jnp.maximum(jnp.minimum(t1x, t2x), jnp.minimum(t1y, t2y))
    tmax = jnp.minimum(jnp.maximum(t1x, t2x), jnp.maximum(t1y, t2y))
    in_box = (jnp.abs(lx) <= bx) & (jnp.abs(ly) <= by)
    use_box = obs.valid & ~((hx == 0.0) & (r > 0.0))
    t_box = jnp.where(in_box, 0.0, jnp.where((tmax >= tmin) & (tmin >= 0.0), tmin, _BIG))
    t_box = jnp.where(use_box, t_box, _BIG)
    # the two end disks at (+-hx, 0)
    b0 = lx * ux + ly * uy
    r2 = r * r
    c1 = (lx - hx) ** 2 + ly ** 2 - r2
    c2 = (lx + hx) ** 2 + ly ** 2 - r2
    b1 = b0 - hx * ux
    b2 = b0 + hx * ux
    d1, d2 = b1 * b1 - c1, b2 * b2 - c2
    s1 = -b1 - jnp.sqrt(jnp.maximum(d1, 0.0))
    s2 = -b2 - jnp.sqrt(jnp.maximum(d2, 0.0))
    s1 = jnp.where(c1 < 0.0, 0.0, jnp.where((d1 >= 0.0) & (s1 >= 0.0), s1, _BIG))
    s2 = jnp.where(c2 < 0.0, 0.0, jnp.where((d2 >= 0.0) & (s2 >= 0.0), s2, _BIG))
    use_c = obs.valid & (r > 0.0)
    t_c = jnp.where(use_c, jnp.minimum(s1, s2), _BIG)
    return jnp.min(jnp.minimum(t_box, t_c), axis=-1, initial=_BIG)


def _cast_disks(ox, oy, cb, sb, cx, cy, radius, mask) -> jax.Array:
    """Fused first-hit kernel against disks (centres cx, cy broadcasting along the last axis)."""
    dx, dy = ox - cx, oy - cy
    b = dx * cb + dy * sb
    c = dx * dx + dy * dy - radius * radius
    d = b * b - c
    t = -b - jnp.sqrt(jnp.maximum(d, 0.0))
    t = jnp.where(c < 0.0, 0.0, jnp.where((d >= 0.0) & (t >= 0.0), t, _BIG))
    return jnp.min(jnp.where(mask, t, _BIG), axis=-1, initial=_BIG)


def ray_obstacles(origin: jax.Array, dirs: jax.Array, obs: Obstacles) -> jax.Array:
    """First-hit distance of rays from one ``origin`` (2,) along unit ``dirs`` (R, 2): (R,).

    _BIG where no footprint is hit; 0 where the origin is inside a footprint.
    """
    o = jax.tree.map(lambda a: a[None], obs)  # (1, M, ...)
    return _cast(origin[0], origin[1], dirs[:, 0:1], dirs[:, 1:2], o)


def ray_disks(origin: jax.Array, dirs: jax.Array, centres: jax.Array, radius: float,
              mask: jax.Array) -> jax.Array:
    """First-hit distance of rays from ``origin`` to disks ``centres`` (N, 2) where ``mask``."""
    return _cast_disks(origin[0], origin[1], dirs[:, 0:1], dirs[:, 1:2], centres[None, :, 0],
                       centres[None, :, 1], radius, mask[None])


def nearest_k(obs: Obstacles, point: jax.Array, k: int) -> Obstacles:
    """The ``k`` footprints nearest to ``point`` (broad phase for ray casting)."""
    sdf = footprint_sdf(point, obs)
    _, idx = jax.lax.top_k(-sdf, k)
    return jax.tree.map(lambda a: a[idx], obs)


def lidar_scan(pos: jax.Array, yaw: jax.Array, obs: Obstacles, beam_angles: jax.Array,
               max_range: float, robot_radius: float, visible: jax.Array | None = None,
               broad_phase_k: int = 0) -> jax.Array:
    """Noise-free scans of every robot: (A, B) in [0, max_range].

    pos (A, 2), yaw (A,), beam_angles (B,) relative to the heading. Robots see the footprints
    and the other robots' disks (their own body is excluded); ``visible`` (A,) masks robots
    that others can see (default all). ``broad_phase_k > 0`` casts each robot's rays only
    against its k nearest footprints (exact when the k-th nearest is beyond ``max_range``).
    """
    num_agents = pos.shape[0]
    if visible is None:
        visible = jnp.ones((num_agents,), bool)
    ang = yaw[:, None] + beam_angles[None, :]
    cb, sb = jnp.cos(ang)[..., None], jnp.sin(ang)[..., None]  # (A, B, 1)
    ox, oy = pos[:, 0, None, None], pos[:, 1, None, None]  # (A, 1, 1)
    if broad_phase_k and broad_phase_k < obs.count:
        near = jax.vmap(lambda p: nearest_k(obs, p, broad_phase_k))(pos)  # (A, K, ...)
        o = jax.tree.map(lambda a: a[:, None], near)  # (A, 1, K, ...)
    else:
        o = jax.tree.map(lambda a: a[None, None], obs)  # (1, 1, M, ...)
    t_obs = _cast(ox, oy, cb, sb, o)
    not_self = (~jnp.eye(num_agents, dtype=bool) & visible[None, :])[:, None, :]  # (A, 1, A)
    t_rob = _cast_disks(ox, oy, cb, sb, pos[None, None, :, 0], pos[None, None, :, 1], robot_radius, not_self)
    return jnp.clip(jnp.minimum(t_obs, t_rob), 0.0, max_range)


def clearance(pos: jax.Array, obs: Obstacles, robot_radius: float,
              present: jax.Array | None = None) -> tuple[jax.Array, jax.Array]:
    """Clearance of every robot disk: (to obstacles (A,), to other robots (A,)).

    Clearance is the gap between the robot's disk and the nearest footprint / robot disk
    (negative when they overlap). ``present`` (A,) masks robots that count as bodies.
    """
    num_agents = pos.shape[0]
    if present is None:
        present = jnp.ones((num_agents,), bool)
    d_obs = jnp.min(footprint_sdf(pos, obs), axis=-1, initial=_BIG) - robot_radius
    dd = jnp.linalg.norm(pos[:, None, :] - pos[None, :, :] + 0.0, axis=-1)
    mask = ~jnp.eye(num_agents, dtype=bool) & present[None, :]
    d_rob = jnp.min(jnp.where(mask, dd, _BIG), axis=-1, initial=_BIG) - 2.0 * robot_radius
    return d_obs, d_rob
