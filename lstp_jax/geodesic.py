"""The geodesic goal distance among the static obstacles, for the goal term's optional
``RewardConfig.progress = "geodesic"`` (not in the paper; off by default).

The spec's goal term pays the fall of ||[d, psi]||, the straight-line goal distance d and the
goal angle psi. Where the way to the goal is a detour, every metre of it first costs reward. With
``geodesic`` the term measures d along the shortest collision-free way instead, and psi against
the direction that way leaves the robot, both read from a distance field: the approach of
navigation benchmarks that reward the fall of the geodesic distance (Habitat's PointNav). The field
is a training-time signal only; the policy still sees its LiDAR and the straight-line goal.

* ``goal_field``: the geodesic distance (m) from every cell of a square grid
  (``RewardConfig.geodesic_res``, covering the arena plus ``geodesic_margin``) to the goal, an
  eikonal solution over the cells whose centre clears every footprint by the robot's radius plus
  the collision distance (``feasibility.grown_radius``'s rule, the planner's). Unreachable cells
  hold ``UNREACHABLE``.
* ``lookup``: the field at a point: bilinear between the four nearest cells, or next to blocked
  cells the least, over the 3 x 3 cells around it, of a cell's value plus the straight distance
  to its centre.
* ``measure``: ||[g, psi_g]|| at a pose, with g the looked-up distance and psi_g the signed angle
  from the heading to the field's descent direction (central differences of ``lookup``); ``ok``
  False where any lookup misses (outside the grid, or no free cell near), and the goal term then
  uses the spec's measure for both ends of that step.
* ``refresh``: the fields of agents whose goal changed, at most ``budget`` per call. Under
  ``jax.vmap`` the budget is shared by the whole batch (the longest-waiting agents first), so the
  cost per batched step is ``budget`` fields, not one per environment; an agent waiting for its
  field is rewarded on the spec's measure meanwhile.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_batching import custom_vmap

from .feasibility import grown_radius
from .geometry import footprint_sdf
from .types import Obstacles

UNREACHABLE = 1e9
"""Field value of a cell with no free path to the goal (and of blocked cells)."""
NO_GOAL = 1e9
"""The goal coordinate an agent's field is for before it has one (finite, so that checks for
non-finite state pass; no goal lies there)."""


@dataclass(frozen=True)
class Grid:
    """Cell-centre layout: x = x0 + res * (col + 0.5), y = y0 + res * (row + 0.5)."""

    x0: float
    y0: float
    res: float
    nx: int
    ny: int
    grow: float  # clearance a free cell's centre needs from every footprint

    @property
    def shape(self) -> tuple[int, int]:
        return self.ny, self.nx


def grid_of(config) -> Grid:
    """The field grid of an environment ``Config``: the arena (centred on the origin) plus
    ``reward.geodesic_margin`` on each side at ``reward.geodesic_res``."""
    rw, w = config.reward, config.world
    res, margin = float(rw.geodesic_res), float(rw.geodesic_margin)
    hx, hy = w.arena[0] / 2 + margin, w.arena[1] / 2 + margin
    nx, ny = int(math.ceil(2 * hx / res)), int(math.ceil(2 * hy / res))
    return Grid(x0=-nx * res / 2, y0=-ny * res / 2, res=res, nx=nx, ny=ny, grow=float(grown_radius(config)))


def cell_centres(g: Grid) -> tuple[np.ndarray, np.ndarray]:
    """(xs (nx,), ys (ny,)) cell-centre coordinates."""
    return (g.x0 + g.res * (np.arange(g.nx) + 0.5)).astype(np.float32), \
        (g.y0 + g.res * (np.arange(g.ny) + 0.5)).astype(np.float32)


def free_cells(obstacles: Obstacles, g: Grid) -> jax.Array:
    """(ny, nx) bool: the cell centre clears every footprint by more than ``g.grow``."""
    xs, ys = cell_centres(g)
    pts = jnp.stack(jnp.meshgrid(jnp.asarray(xs), jnp.asarray(ys)), -1)  # (ny, nx, 2)
    return jnp.min(footprint_sdf(pts, obstacles), axis=-1) > g.grow


def goal_field(obstacles: Obstacles, goal: jax.Array, g: Grid) -> jax.Array:
    """(ny, nx) float32 geodesic distance (m) from each free cell to ``goal`` (2,): the eikonal
    equation |grad d| = 1 on the free cells, seeded with the straight distance at the free cells of
    the 3 x 3 around the goal's cell, solved by Jacobi sweeps of the first-order upwind update until nothing
    changes: each cell from the smaller of its two x- and of its two y-neighbours, and the same
    stencil turned by 45 degrees over its diagonal neighbours, whichever is less. Unlike an
    8-neighbour graph distance (up to 8 % long, its descent directions snapped to multiples of 45
    degrees) it is nearly isotropic: in open space the straight distance to first order, with its
    gradient at the goal; round a disk 2-3 % long, its direction within ~10 degrees of the tangent
    (tests/test_geodesic.py). ``UNREACHABLE`` on blocked and unreachable cells."""
    free = free_cells(obstacles, g)
    xs, ys = cell_centres(g)
    h = np.float32(g.res)
    col = jnp.clip(jnp.floor((goal[0] - g.x0) / g.res).astype(jnp.int32), 0, g.nx - 1)
    row = jnp.clip(jnp.floor((goal[1] - g.y0) / g.res).astype(jnp.int32), 0, g.ny - 1)
    rr, cc = jnp.arange(g.ny)[:, None], jnp.arange(g.nx)[None, :]
    near = (jnp.abs(rr - row) <= 1) & (jnp.abs(cc - col) <= 1) & free
    straight = jnp.hypot(jnp.asarray(xs)[None, :] - goal[0], jnp.asarray(ys)[:, None] - goal[1])
    big = jnp.float32(UNREACHABLE)
    d0 = jnp.where(near, straight, big).astype(jnp.float32)

    hd = np.float32(g.res * math.sqrt(2.0))

    def upwind(a, b, step):  # the first-order update from the nearer neighbour on two orthogonal axes
        lo, diff = jnp.minimum(a, b), jnp.abs(a - b)
        both = (a + b + jnp.sqrt(jnp.maximum(2 * step * step - diff * diff, 0.0))) / 2
        return jnp.where(diff < step, both, lo + step), lo

    def relax(d):
        p = jnp.pad(d, 1, constant_values=UNREACHABLE)
        sh = lambda dr, dc: p[1 + dr:1 + dr + g.ny, 1 + dc:1 + dc + g.nx]  # noqa: E731
        axes, lo = upwind(jnp.minimum(sh(0, -1), sh(0, 1)), jnp.minimum(sh(-1, 0), sh(1, 0)), h)
        # the same stencil turned by 45 degrees (the diagonal neighbours, sqrt(2) cells apart)
        diag, _ = upwind(jnp.minimum(sh(-1, -1), sh(1, 1)), jnp.minimum(sh(-1, 1), sh(1, -1)), hd)
        new = jnp.minimum(axes, diag)
        return jnp.where(free & (lo < UNREACHABLE / 2), jnp.minimum(d, new), d)

    def body(c):
        d, _ = c
        n = relax(relax(d))
        return n, jnp.any(n < d - 1e-6)

    d, _ = jax.lax.while_loop(lambda c: c[1], body, (d0, jnp.asarray(True)))
    return d


def lookup(field: jax.Array, p: jax.Array, g: Grid) -> tuple[jax.Array, jax.Array]:
    """The field at points ``p`` (..., 2): (value (...), ok (...)). Bilinear between the four
    nearest cell centres where all four have a value; elsewhere (next to blocked cells) the least,
    over the 3 x 3 cells around the point, of a cell's value plus the straight distance to its
    centre. ``field`` is one (ny, nx) field for every point, or one per point: (..., ny, nx) with
    p's leading axes. ``ok`` is False outside the grid or where no cell near has a value."""
    flat = field.reshape(field.shape[:-2] + (-1,))

    def at(r, c):  # field values at integer cells (clipped into the grid) and whether they count
        valid = (r >= 0) & (r < g.ny) & (c >= 0) & (c < g.nx)
        idx = jnp.clip(r, 0, g.ny - 1) * g.nx + jnp.clip(c, 0, g.nx - 1)
        v = flat[idx] if flat.ndim == 1 else jnp.take_along_axis(flat, idx[..., None], axis=-1)[..., 0]
        return v, valid & (v < UNREACHABLE / 2)

    fx, fy = (p[..., 0] - g.x0) / g.res - 0.5, (p[..., 1] - g.y0) / g.res - 0.5  # in cell-centre units
    c0, r0 = jnp.floor(fx).astype(jnp.int32), jnp.floor(fy).astype(jnp.int32)
    tx, ty = fx - c0, fy - r0
    (v00, k00), (v01, k01) = at(r0, c0), at(r0, c0 + 1)
    (v10, k10), (v11, k11) = at(r0 + 1, c0), at(r0 + 1, c0 + 1)
    bilinear = (1 - ty) * ((1 - tx) * v00 + tx * v01) + ty * ((1 - tx) * v10 + tx * v11)
    four = k00 & k01 & k10 & k11
    col = jnp.floor((p[..., 0] - g.x0) / g.res).astype(jnp.int32)
    row = jnp.floor((p[..., 1] - g.y0) / g.res).astype(jnp.int32)
    best = jnp.full(p.shape[:-1], UNREACHABLE, jnp.float32)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            v, k = at(row + dr, col + dc)
            cx, cy = g.x0 + g.res * (col + dc + 0.5), g.y0 + g.res * (row + dr + 0.5)
            best = jnp.where(k, jnp.minimum(best, v + jnp.hypot(p[..., 0] - cx, p[..., 1] - cy)), best)
    inside = (col >= 0) & (col < g.nx) & (row >= 0) & (row < g.ny)
    value = jnp.where(four, bilinear, best)
    return value, inside & (four | (best < UNREACHABLE / 2))


def measure(field: jax.Array, pos: jax.Array, yaw: jax.Array, g: Grid, with_angle: bool = True):
    """The geodesic goal measure at poses (A, 2), (A,) of fields (A, ny, nx): (||[g, psi_g]|| or g
    (A,), ok (A,)). psi_g is the signed angle from the heading to minus the gradient of ``lookup``
    (central differences at +-res / 2)."""
    h = g.res / 2
    value, ok = lookup(field, pos, g)
    if not with_angle:
        return value, ok
    ex, ey = jnp.array([h, 0.0], jnp.float32), jnp.array([0.0, h], jnp.float32)
    vals = [lookup(field, pos + e, g) for e in (ex, -ex, ey, -ey)]
    gx = (vals[0][0] - vals[1][0]) / (2 * h)
    gy = (vals[2][0] - vals[3][0]) / (2 * h)
    ok = ok & vals[0][1] & vals[1][1] & vals[2][1] & vals[3][1] & (gx * gx + gy * gy > 1e-6)
    psi = jnp.arctan2(-gy, -gx) - yaw
    psi = jnp.arctan2(jnp.sin(psi), jnp.cos(psi))
    return jnp.sqrt(value ** 2 + psi ** 2), ok


def _refresh_batch(obstacles: Obstacles, goals: jax.Array, field: jax.Array, field_goal: jax.Array,
                   wait: jax.Array, budget: int, g: Grid):
    """``refresh`` over a batch: obstacles (E, M, ...), goals / field_goal (E, A, 2), field (E, A, ny, nx),
    wait (E, A). At most ``budget`` fields are computed, for the agents that have waited longest."""
    e, a = goals.shape[:2]
    n = e * a
    k = min(int(budget), n)
    goals_f, fg_f, wait_f = goals.reshape(n, 2), field_goal.reshape(n, 2), wait.reshape(n)
    field_f = field.reshape((n,) + field.shape[2:])
    need = jnp.any(fg_f != goals_f, axis=-1)  # NO_GOAL (no field yet) never equals a goal
    prio = jnp.where(need, wait_f.astype(jnp.float32) + 1.0 - jnp.arange(n) / (2.0 * n), -1.0)
    _, idx = jax.lax.top_k(prio, k)
    sel = need[idx]

    def compute(field_f, fg_f):
        obs_k = jax.tree.map(lambda x: x[idx // a], obstacles)
        new = jax.vmap(lambda o, q: goal_field(o, q, g))(obs_k, goals_f[idx])
        field_f = field_f.at[idx].set(jnp.where(sel[:, None, None], new, field_f[idx]))
        fg_f = fg_f.at[idx].set(jnp.where(sel[:, None], goals_f[idx], fg_f[idx]))
        return field_f, fg_f

    field_f, fg_f = jax.lax.cond(jnp.any(need), compute, lambda f, q: (f, q), field_f, fg_f)
    chosen = jnp.zeros((n,), bool).at[idx].set(sel)
    wait_f = jnp.where(need & ~chosen, wait_f + 1, 0)
    return field_f.reshape(field.shape), fg_f.reshape(field_goal.shape), wait_f.reshape(wait.shape)


def refresh(obstacles: Obstacles, goals: jax.Array, field: jax.Array, field_goal: jax.Array,
            wait: jax.Array, budget: int, g: Grid):
    """One environment's fields brought up to its goals (A, 2): (field (A, ny, nx), field_goal (A, 2),
    wait (A,)). An agent needs a field when ``field_goal`` differs from its goal; at most ``budget``
    are computed per call (longest ``wait`` first, then the lowest index), the others wait a step.
    Under ``jax.vmap`` the budget is shared by the batch (see the module docstring)."""
    @custom_vmap
    def f(obstacles, goals, field, field_goal, wait):
        out = _refresh_batch(jax.tree.map(lambda x: x[None], obstacles), goals[None], field[None],
                             field_goal[None], wait[None], budget, g)
        return jax.tree.map(lambda x: x[0], out)

    @f.def_vmap
    def rule(axis_size, in_batched, obstacles, goals, field, field_goal, wait):
        args = (obstacles, goals, field, field_goal, wait)
        args = jax.tree.map(lambda x, b: x if b else jnp.broadcast_to(x, (axis_size,) + jnp.shape(x)),
                            args, tuple(in_batched))
        out = _refresh_batch(*args, budget, g)
        return out, (True, True, True)

    return f(obstacles, goals, field, field_goal, wait)
