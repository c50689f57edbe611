"""Analytic ray casting and clearance against obstacle footprints and robot disks.

Pure array functions, vectorised over rays x primitives (no Python loops over traced values,
no ``lax.cond``). Every footprint is a rotated rectangle of half-extents (hx, hy) swept by a
disk of radius r (see ``lstp_jax.types``), with ``r == 0 or hy == 0``: a box (r == 0), a
stadium (hy == 0, hx > 0) or a disk (hx == hy == 0).

Ray casting (``lidar_scan``, ``ray_obstacles``) is split in two stages so that the inner
(ray x footprint) loop is only multiply-adds, compares and selects, two divisions and one
square root, with no trigonometry:

1. per (origin, footprint), ``_prepare``: the origin in the footprint frame, reflected into the
   first quadrant (the footprint is symmetric about both local axes), so it sits at
   (x0, y0) >= 0; the coefficients that turn a beam direction into the reflected local
   direction (for ``lidar_scan`` the robot heading is folded in too, so beams enter as the
   per-beam constants cos / sin of the beam angle); the numerators of the two candidate faces;
   and whether the origin is inside the footprint (then every ray from it reads 0);
2. per (ray, footprint), ``_hit``: from outside, the first hit of the convex footprint is one of
   * the face y = Y (Y = hy + r) at t_y = (Y - y0) / u_y, if it lands within |x| <= hx
     (the flat side of a box or a stadium);
   * the face x = hx of a box at t_x = (hx - x0) / u_x, if it lands within |y| <= Y;
   * for r > 0, the cap circle of radius r at (+-hx, 0), the sign taken from the axial
     coordinate where the ray enters the slab |y| <= Y (a ray can only enter the stadium
     through that cap; the same argument as Inigo Quilez's capsule intersector). The
     discriminant is r^2 - (perpendicular distance of the centre)^2, which has no cancellation
     of two large terms (about 6x smaller float32 error than b^2 - c at 4 m).

The footprint loop is a ``fori_loop`` over groups of ``_GROUP`` footprints (unrolled inside)
on arrays with the beams as the minor axis, padded to a multiple of 8 lanes. On XLA:CPU this
layout matters (see ``docs/benchmarks.md``): a min-reduction over a footprint axis is many
times slower, and a fully unrolled chain gets fused into its consumers inside the env step and
recomputed there (e.g. once per stacked frame).
A ray whose origin lies inside a footprint (or another robot's disk) reads 0.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from .types import Obstacles

_BIG = 1e9
_GROUP = 5  # footprints per unrolled group of the first-hit loop (35 = 7 x 5, 30 = 6 x 5)
_LANES = 8  # beams are padded to a multiple of this (no scalar remainder loop)


def _local(points: jax.Array, obs: Obstacles):
    """``points`` (..., 2) in every footprint's frame: (x, y), each (..., M).

    Written with separate x / y arrays (no trailing axis of size 2, whose reductions XLA:CPU
    runs as slow small library calls)."""
    dx = points[..., 0, None] - obs.pos[..., 0]
    dy = points[..., 1, None] - obs.pos[..., 1]
    c, s = jnp.cos(obs.yaw), jnp.sin(obs.yaw)
    return c * dx + s * dy, c * dy - s * dx


def footprint_sdf(points: jax.Array, obs: Obstacles) -> jax.Array:
    """Signed distance from ``points`` (..., 2) to every footprint: (..., M); < 0 inside.

    Padding obstacles (valid == False) read +_BIG.
    """
    lx, ly = _local(points, obs)
    qx = jnp.abs(lx) - obs.half[..., 0]
    qy = jnp.abs(ly) - obs.half[..., 1]
    outside = jnp.sqrt(jnp.maximum(qx, 0.0) ** 2 + jnp.maximum(qy, 0.0) ** 2)
    inside = jnp.minimum(jnp.maximum(qx, qy), 0.0)
    return jnp.where(obs.valid, outside + inside - obs.radius, _BIG)


def nearest_point(points: jax.Array, obs: Obstacles) -> jax.Array:
    """Closest point of every footprint's boundary region to ``points`` (..., 2): (..., M, 2).

    For a point outside a footprint this is the closest boundary point (used by NH-ORCA and
    tests); for a point inside it is the point itself.
    """
    lx, ly = _local(points, obs)
    hx, hy, r = obs.half[..., 0], obs.half[..., 1], obs.radius
    kx, ky = jnp.clip(lx, -hx, hx), jnp.clip(ly, -hy, hy)  # closest point of the rectangle core
    ox, oy = lx - kx, ly - ky
    n = jnp.sqrt(ox * ox + oy * oy)
    f = jnp.minimum(1.0, r / jnp.maximum(n, 1e-12))
    out = n > r
    sx, sy = jnp.where(out, kx + ox * f, lx), jnp.where(out, ky + oy * f, ly)
    c, s = jnp.cos(obs.yaw), jnp.sin(obs.yaw)
    return jnp.stack([c * sx - s * sy + obs.pos[..., 0], s * sx + c * sy + obs.pos[..., 1]], -1)


# -- ray casting ---------------------------------------------------------------------------

def _prepare(ox: jax.Array, oy: jax.Array, obs: Obstacles) -> tuple[dict, jax.Array]:
    """Per (origin, footprint) terms of ``_hit``; ``ox, oy`` broadcast against ``obs`` leaves.

    Returns (terms, inside): a dict of arrays of the broadcast shape, and whether the origin is
    inside the footprint. Padding footprints never hit and are never inside.
    """
    cx, cy = obs.pos[..., 0], obs.pos[..., 1]
    cm, sm = jnp.cos(obs.yaw), jnp.sin(obs.yaw)
    hx, hy, r = obs.half[..., 0], obs.half[..., 1], obs.radius
    valid = obs.valid
    dx, dy = ox - cx, oy - cy
    lx = cm * dx + sm * dy  # origin in the footprint frame
    ly = -sm * dx + cm * dy
    one = jnp.ones_like(lx)
    sx = jnp.where(lx < 0, -one, one)  # reflect into the first quadrant
    sy = jnp.where(ly < 0, -one, one)
    x0, y0 = jnp.abs(lx), jnp.abs(ly)
    ys = hy + r  # half-width of the slab |y| <= ys
    ny = y0 - ys
    out_y = ny > 0  # outside the slab: the face y = ys faces the origin
    has_r = valid & (r > 0)
    r2 = r * r
    inside = valid & ((~out_y & (x0 <= hx)) | (has_r & ((x0 - hx) ** 2 + y0 ** 2 < r2)))
    is_box = valid & (r <= 0)
    terms = {
        # reflected local direction of a ray with direction (cb, sb): (ax cb + bx sb, ay cb + by sb)
        "ax": sx * cm, "bx": sx * sm, "ay": -sy * sm, "by": sy * cm,
        "x0": x0, "y0": y0,
        "nny": -ny,  # -(y0 - ys): t_y = nny / uy
        "hb": jnp.where(valid & out_y, hx, -1.0),  # body-face extent (-1: never)
        "in_y": ~out_y,  # the origin is inside the slab |y| <= ys
        "x0p": x0 - hx, "x0m": x0 + hx, "ys": ys,
        "nnx": jnp.where(is_box & (x0 > hx), hx - x0, -_BIG),  # t_x = nnx / ux
        "r2": jnp.where(has_r, r2, -1.0),  # no cap: never hit
    }
    return terms, inside


def _hit(p: dict, cb: jax.Array, sb: jax.Array, t: jax.Array) -> jax.Array:
    """min(t, first hit) of rays with direction (cb, sb) against the prepared footprints ``p``
    (broadcasting), ignoring origins inside (the caller zeroes those). Minima are written as
    compare + select: XLA's NaN-propagating ``minimum`` costs two more instructions."""
    ux = p["ax"] * cb + p["bx"] * sb
    uy = p["ay"] * cb + p["by"] * sb
    x0, y0 = p["x0"], p["y0"]
    ty = p["nny"] / uy
    ax_y = x0 + ty * ux
    t = jnp.where((ty > 0) & (jnp.abs(ax_y) <= p["hb"]) & (ty < t), ty, t)
    right = (ax_y >= 0) | p["in_y"]  # which cap
    ocx = jnp.where(right, p["x0p"], p["x0m"])
    b = ocx * ux + y0 * uy
    cr = ocx * uy - y0 * ux  # distance of the cap centre from the ray line (signed)
    h = p["r2"] - cr * cr  # = b^2 - |oc|^2 + r^2, without the cancellation of two large terms
    tc = -b - jnp.sqrt(jnp.where(h > 0, h, 0.0))
    t = jnp.where((h >= 0) & (b < 0) & (tc < t), tc, t)
    tx = p["nnx"] / ux
    return jnp.where((tx > 0) & (jnp.abs(y0 + tx * uy) <= p["ys"]) & (tx < t), tx, t)


def _heading(terms: dict, cy, sy) -> dict:
    """Fold a robot heading (cos, sin) into the direction coefficients, so ``_hit`` takes beam
    directions relative to the heading: world (cb', sb') = R(yaw) (cb, sb)."""
    ax, bx, ay, by = terms["ax"], terms["bx"], terms["ay"], terms["by"]
    return dict(terms, ax=ax * cy + bx * sy, bx=bx * cy - ax * sy, ay=ay * cy + by * sy, by=by * cy - ay * sy)


def _prepare_disks(ox, oy, cx, cy, radius, mask) -> tuple[dict, jax.Array]:
    """Per (origin, disk) terms of ``_hit_disks`` and whether the origin is inside the disk."""
    dx, dy = ox - cx, oy - cy
    c = dx * dx + dy * dy - radius * radius
    r2 = jnp.broadcast_to(jnp.where(mask, radius * radius, -1.0), c.shape)
    return {"dx": dx, "dy": dy, "r2": r2}, mask & (c < 0)


def _hit_disks(p: dict, cb: jax.Array, sb: jax.Array, t: jax.Array) -> jax.Array:
    """min(t, first hit) of rays with direction (cb, sb) against prepared disks."""
    b = p["dx"] * cb + p["dy"] * sb
    cr = p["dx"] * sb - p["dy"] * cb
    h = p["r2"] - cr * cr
    tc = -b - jnp.sqrt(jnp.where(h > 0, h, 0.0))
    return jnp.where((h >= 0) & (b < 0) & (tc < t), tc, t)


def _min_over(hit, terms: dict, cb: jax.Array, sb: jax.Array, init: jax.Array) -> jax.Array:
    """Fold ``hit(terms[..., m:m+1], cb, sb, t)`` over the primitives m (last axis of the
    ``terms``, broadcasting against the last axis of (cb, sb); padded to whole groups with
    primitives that never hit).

    A ``fori_loop`` over groups of ``_GROUP`` primitives, each group unrolled: the loop boundary
    keeps XLA from fusing the whole chain into its consumers (which then recompute it, e.g. once
    per stacked frame) or the per-primitive terms into the loop (recomputing them per beam).
    """
    n = next(iter(terms.values())).shape[-1]
    groups = -(-n // _GROUP)
    init = init.astype(jnp.result_type(cb, sb, *(v for v in terms.values() if v.dtype != bool)))

    def group(g, t):
        sl = {k: jax.lax.dynamic_slice_in_dim(v, g * _GROUP, _GROUP, axis=-1) for k, v in terms.items()}
        for m in range(_GROUP):
            t = hit({k: v[..., m:m + 1] for k, v in sl.items()}, cb, sb, t)
        return t

    return jax.lax.fori_loop(0, groups, group, init)


def _pad_last(a: jax.Array, n: int, value) -> jax.Array:
    """Pad the last axis of ``a`` to a multiple of ``_GROUP`` with ``value``."""
    extra = -n % _GROUP
    if not extra:
        return a
    return jnp.concatenate([a, jnp.full(a.shape[:-1] + (extra,), value, a.dtype)], axis=-1)


def _pad_obstacles(obs: Obstacles) -> Obstacles:
    """Pad the footprint axis (last axis of the scalar leaves) with invalid footprints."""
    n = obs.valid.shape[-1]
    if n % _GROUP == 0:
        return obs
    extra = -n % _GROUP
    def pad(a, value):
        shape = a.shape[:obs.valid.ndim - 1] + (extra,) + a.shape[obs.valid.ndim:]
        return jnp.concatenate([a, jnp.full(shape, value, a.dtype)], axis=obs.valid.ndim - 1)
    return Obstacles(shape=pad(obs.shape, 0), pos=pad(obs.pos, 0.0), yaw=pad(obs.yaw, 0.0),
                     half=pad(obs.half, 0.0), radius=pad(obs.radius, 0.0), valid=pad(obs.valid, False))


def ray_obstacles(origin: jax.Array, dirs: jax.Array, obs: Obstacles) -> jax.Array:
    """First-hit distance of rays from one ``origin`` (2,) along unit ``dirs`` (R, 2): (R,).

    _BIG where no footprint is hit; 0 where the origin is inside a footprint.
    """
    terms, inside = _prepare(origin[0], origin[1], _pad_obstacles(obs))  # (M,)
    t = _min_over(_hit, terms, dirs[:, 0], dirs[:, 1], jnp.full(dirs.shape[:1], _BIG, dirs.dtype))
    return jnp.where(jnp.any(inside), 0.0, t)


def ray_disks(origin: jax.Array, dirs: jax.Array, centres: jax.Array, radius: float,
              mask: jax.Array) -> jax.Array:
    """First-hit distance of rays from ``origin`` to disks ``centres`` (N, 2) where ``mask``."""
    n = mask.shape[0]
    terms, inside = _prepare_disks(origin[0], origin[1], _pad_last(centres[:, 0], n, 0.0),
                                   _pad_last(centres[:, 1], n, 0.0), radius, _pad_last(mask, n, False))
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
    nb = beam_angles.shape[0]
    pad = -nb % _LANES
    ba = jnp.concatenate([beam_angles, jnp.zeros((pad,), beam_angles.dtype)]) if pad else beam_angles
    cb, sb = jnp.cos(ba)[None, :], jnp.sin(ba)[None, :]  # (1, B): beam directions in the robot frame
    cy, sy = jnp.cos(yaw)[:, None], jnp.sin(yaw)[:, None]  # (A, 1)
    ox, oy = pos[:, 0:1], pos[:, 1:2]  # (A, 1)
    if broad_phase_k and broad_phase_k < obs.count:
        o = jax.vmap(lambda p: nearest_k(obs, p, broad_phase_k))(pos)  # (A, K)
    else:
        o = jax.tree.map(lambda a: a[None], obs)  # (1, M)
    terms, inside = _prepare(ox, oy, _pad_obstacles(o))  # (A, M)
    terms = _heading(terms, cy, sy)
    t = _min_over(_hit, terms, cb, sb, jnp.full((num_agents, nb + pad), _BIG, cb.dtype))
    blocked = jnp.any(inside, axis=-1)
    if num_agents > 1:  # the other robots' disks
        not_self = _pad_last(~jnp.eye(num_agents, dtype=bool) & visible[None, :], num_agents, False)
        px, py = (_pad_last(pos[None, :, i], num_agents, 0.0) for i in (0, 1))
        dterms, dinside = _prepare_disks(ox, oy, px, py, robot_radius, not_self)
        dx, dy = dterms["dx"], dterms["dy"]  # origin - centre, rotated into the robot frame
        dterms = {"dx": dx * cy + dy * sy, "dy": dy * cy - dx * sy, "r2": dterms["r2"]}
        t = _min_over(_hit_disks, dterms, cb, sb, t)
        blocked = blocked | jnp.any(dinside, axis=-1)
    return jnp.clip(jnp.where(blocked[:, None], 0.0, t[:, :nb]), 0.0, max_range)


def disk_gap(points: jax.Array, others: jax.Array, obs: Obstacles, robot_radius: float) -> jax.Array:
    """Gap (A,) between robot ``i``'s disk at ``points[i]`` and the nearest footprint or other
    robot's disk at ``others[j]`` (j != i); negative when they overlap.

    The contact test of the motion bisection in ``lstp_jax.env`` (x / y kept apart: XLA:CPU
    runs reductions over a trailing axis of size 2 as slow library calls)."""
    d_obs = jnp.min(footprint_sdf(points, obs), axis=-1, initial=_BIG) - robot_radius
    dx = points[:, None, 0] - others[None, :, 0]
    dy = points[:, None, 1] - others[None, :, 1]
    dd = jnp.where(jnp.eye(points.shape[0], dtype=bool), _BIG, dx * dx + dy * dy)
    d_rob = jnp.sqrt(jnp.min(dd, axis=-1)) - 2.0 * robot_radius
    return jnp.minimum(d_obs, d_rob)


def clearance(pos: jax.Array, obs: Obstacles, robot_radius: float) -> tuple[jax.Array, jax.Array]:
    """Clearance of every robot disk: (to obstacles (A,), to other robots (A,)).

    Clearance is the gap between the robot's disk and the nearest footprint / robot disk
    (negative when they overlap).
    """
    num_agents = pos.shape[0]
    d_obs = jnp.min(footprint_sdf(pos, obs), axis=-1, initial=_BIG) - robot_radius
    dx = pos[:, None, 0] - pos[None, :, 0]
    dy = pos[:, None, 1] - pos[None, :, 1]
    dd = jnp.sqrt(dx * dx + dy * dy)
    mask = ~jnp.eye(num_agents, dtype=bool)
    d_rob = jnp.min(jnp.where(mask, dd, _BIG), axis=-1, initial=_BIG) - 2.0 * robot_radius
    return d_obs, d_rob
