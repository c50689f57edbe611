"""Analytic ray casting and clearance against obstacle footprints and robot disks.

Pure array functions, vectorised over rays x primitives (no Python loops over traced values,
no ``lax.cond``). Every footprint is a rotated rectangle of half-extents (hx, hy) swept by a
disk of radius r (see ``lstp_jax.types``), with ``r == 0 or hy == 0``: a box (r == 0), a
stadium (hy == 0, hx > 0) or a disk (hx == hy == 0).

Ray casting (``lidar_scan``, ``ray_obstacles``) is split in two stages so the inner
(ray x footprint) loop is only multiply-adds, compares, two divisions and one square root:

1. per (origin, footprint), ``_prepare``: the origin in the footprint frame, reflected into the
   first quadrant (the footprint is symmetric about both local axes), so the origin is at
   (X0, Y0) >= 0; the coefficients that turn a world direction (cos, sin) into the reflected
   local direction; the numerators of the two candidate faces and the cap-circle constants;
   and whether the origin is inside the footprint (then every ray from it reads 0);
2. per (ray, footprint), ``_hit``: the first hit of the convex footprint from outside is one of
   * the face y = Y (Y = hy + r) at t_y = (Y0 - Y) / -u_y, when it lands within |x| <= hx
     (the flat side of a box or stadium);
   * the face x = hx of a box at t_x = (X0 - hx) / -u_x, when it lands within |y| <= Y;
   * for r > 0, the cap circle of radius r at (+-hx, 0), the sign taken from the axial
     coordinate where the ray enters the slab |y| <= Y (it can only enter the stadium
     through that cap: the same argument as Inigo Quilez's capsule intersector).

The inner loop runs over footprints as an unrolled chain of element-wise minima on arrays with
the rays (beams) as the minor axis, which XLA fuses into one vectorised loop; a min-reduction
over a footprint axis is many times slower on CPU (measured: see ``docs/benchmarks.md``).
A ray whose origin lies inside a footprint (or another robot's disk) reads 0.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from .types import Obstacles

_BIG = 1e9
_UNROLL_MAX = 64  # footprint loops longer than this run as lax.scan (compile time)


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


# -- ray casting ---------------------------------------------------------------------------

def _prepare(ox: jax.Array, oy: jax.Array, obs: Obstacles) -> tuple[dict, jax.Array]:
    """Per (origin, footprint) terms of ``_hit``; ``ox, oy`` broadcast against ``obs`` leaves.

    Returns (terms, inside): a dict of arrays of the broadcast shape, and whether the origin is
    inside the footprint. Padding footprints never hit and are never "inside".
    """
    cx, cy = obs.pos[..., 0], obs.pos[..., 1]
    cm, sm = jnp.cos(obs.yaw), jnp.sin(obs.yaw)
    hx, hy, r = obs.half[..., 0], obs.half[..., 1], obs.radius
    valid = obs.valid
    dx, dy = ox - cx, oy - cy
    lx = cm * dx + sm * dy  # origin in the footprint frame
    ly = -sm * dx + cm * dy
    sx = jnp.where(lx < 0, -1.0, 1.0)  # reflect into the first quadrant
    sy = jnp.where(ly < 0, -1.0, 1.0)
    x0, y0 = jnp.abs(lx), jnp.abs(ly)
    ys = hy + r  # half-width of the slab |y| <= ys
    ny = y0 - ys  # > 0: outside the slab, the face y = ys faces the origin
    has_r = valid & (r > 0)
    r2 = r * r
    c_pos = (x0 - hx) ** 2 + y0 ** 2 - r2  # |origin - cap centre|^2 - r^2 for the caps at +-hx
    c_neg = (x0 + hx) ** 2 + y0 ** 2 - r2
    inside = valid & (((ny <= 0) & (x0 <= hx)) | (has_r & (c_pos < 0)))
    is_box = valid & (r <= 0)
    terms = {
        # reflected local direction: ux = ax cb + bx sb, uy = ay cb + by sb
        "ax": sx * cm, "bx": sx * sm, "ay": -sy * sm, "by": sy * cm,
        "x0": x0, "y0": y0, "ny": ny,
        "hb": jnp.where(valid, hx, -1.0),  # body-face extent (-1: never)
        "hx": hx, "ys": ys,
        "nx": jnp.where(is_box & (x0 > hx), x0 - hx, _BIG),  # box face x = hx numerator
        "c_pos": jnp.where(has_r, c_pos, _BIG), "c_neg": jnp.where(has_r, c_neg, _BIG),
    }
    return terms, inside


def _hit(p: dict, cb: jax.Array, sb: jax.Array) -> jax.Array:
    """First-hit distance (no inside test) of rays with world direction (cb, sb) against the
    prepared footprints ``p`` (broadcasting); _BIG where missed."""
    ux = p["ax"] * cb + p["bx"] * sb
    uy = p["ay"] * cb + p["by"] * sb
    x0, y0 = p["x0"], p["y0"]
    out_y = p["ny"] > 0
    # flat face y = ys
    ty = p["ny"] / (-uy)
    ax_y = x0 + ty * ux
    body = out_y & (ty > 0) & (jnp.abs(ax_y) <= p["hb"])
    # cap circle on the side where the ray enters the slab |y| <= ys
    right = jnp.where(out_y, ax_y, x0) >= 0
    shx = jnp.where(right, p["hx"], -p["hx"])
    b = (x0 - shx) * ux + y0 * uy
    h = b * b - jnp.where(right, p["c_pos"], p["c_neg"])
    tc = -b - jnp.sqrt(jnp.maximum(h, 0.0))
    cap = (h >= 0) & (b < 0)
    # box face x = hx
    tx = p["nx"] / (-ux)
    face_x = (tx > 0) & (jnp.abs(y0 + tx * uy) <= p["ys"])
    t = jnp.where(body, ty, _BIG)
    t = jnp.minimum(t, jnp.where(cap, tc, _BIG))
    return jnp.minimum(t, jnp.where(face_x, tx, _BIG))


def _prepare_disks(ox, oy, cx, cy, radius, mask) -> tuple[dict, jax.Array]:
    dx, dy = ox - cx, oy - cy
    c = dx * dx + dy * dy - radius * radius
    return {"dx": dx, "dy": dy, "c": jnp.where(mask, c, _BIG)}, mask & (c < 0)


def _hit_disks(p: dict, cb: jax.Array, sb: jax.Array) -> jax.Array:
    b = p["dx"] * cb + p["dy"] * sb
    h = b * b - p["c"]
    t = -b - jnp.sqrt(jnp.maximum(h, 0.0))
    return jnp.where((h >= 0) & (b < 0), t, _BIG)


def _min_over(hit, terms: dict, cb: jax.Array, sb: jax.Array, init: jax.Array) -> jax.Array:
    """min(init, min_m hit(terms[..., m:m+1], cb, sb)): the primitive axis is the last axis of
    ``terms`` and broadcasts against the last axis of (cb, sb)."""
    n = next(iter(terms.values())).shape[-1]
    if n <= _UNROLL_MAX:
        t = init
        for m in range(n):
            t = jnp.minimum(t, hit({k: v[..., m:m + 1] for k, v in terms.items()}, cb, sb))
        return t
    xs = {k: jnp.moveaxis(v, -1, 0)[..., None] for k, v in terms.items()}
    t, _ = jax.lax.scan(lambda t, x: (jnp.minimum(t, hit(x, cb, sb)), None), init, xs, unroll=8)
    return t


def ray_obstacles(origin: jax.Array, dirs: jax.Array, obs: Obstacles) -> jax.Array:
    """First-hit distance of rays from one ``origin`` (2,) along unit ``dirs`` (R, 2): (R,).

    _BIG where no footprint is hit; 0 where the origin is inside a footprint.
    """
    terms, inside = _prepare(origin[0], origin[1], obs)  # (M,)
    t = _min_over(_hit, terms, dirs[:, 0], dirs[:, 1], jnp.full(dirs.shape[:1], _BIG, dirs.dtype))
    return jnp.where(jnp.any(inside), 0.0, t)


def ray_disks(origin: jax.Array, dirs: jax.Array, centres: jax.Array, radius: float,
              mask: jax.Array) -> jax.Array:
    """First-hit distance of rays from ``origin`` to disks ``centres`` (N, 2) where ``mask``."""
    terms, inside = _prepare_disks(origin[0], origin[1], centres[:, 0], centres[:, 1], radius, mask)
    t = _min_over(_hit_disks, terms, dirs[:, 0], dirs[:, 1], jnp.full(dirs.shape[:1], _BIG, dirs.dtype))
    return jnp.where(jnp.any(inside), 0.0, t)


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
    against its k nearest footprints (exact when the (k+1)-th nearest is beyond ``max_range``).
    """
    num_agents = pos.shape[0]
    if visible is None:
        visible = jnp.ones((num_agents,), bool)
    ang = yaw[:, None] + beam_angles[None, :]
    cb, sb = jnp.cos(ang), jnp.sin(ang)  # (A, B): beams are the minor axis
    ox, oy = pos[:, 0:1], pos[:, 1:2]  # (A, 1)
    if broad_phase_k and broad_phase_k < obs.count:
        o = jax.vmap(lambda p: nearest_k(obs, p, broad_phase_k))(pos)  # (A, K)
    else:
        o = jax.tree.map(lambda a: a[None], obs)  # (1, M)
    terms, inside = _prepare(ox, oy, o)  # (A, M)
    not_self = ~jnp.eye(num_agents, dtype=bool) & visible[None, :]
    dterms, dinside = _prepare_disks(ox, oy, pos[None, :, 0], pos[None, :, 1], robot_radius, not_self)
    t = jnp.full(cb.shape, _BIG, cb.dtype)
    t = _min_over(_hit, terms, cb, sb, t)
    t = _min_over(_hit_disks, dterms, cb, sb, t)
    blocked = jnp.any(inside, axis=-1) | jnp.any(dinside, axis=-1)
    return jnp.clip(jnp.where(blocked[:, None], 0.0, t), 0.0, max_range)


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
