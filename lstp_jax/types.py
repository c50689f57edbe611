"""Array types shared by the simulator modules (gymnax / Jumanji style pytrees).

Obstacle footprints are all one primitive: a rectangle of half-extents ``half`` = (hx, hy) in
the obstacle's local frame (rotated by ``yaw`` about ``pos``), Minkowski-summed with a disk of
``radius`` r. With the constraint ``r == 0 or hy == 0`` this covers every shape of SPEC §4:

| shape    | half        | radius |
|----------|-------------|--------|
| sphere   | (0, 0)      | 0.5    |
| cube     | (0.5, 0.5)  | 0      |
| capsule  | (1.0, 0)    | 0.5    |  (a 2 m segment swept by 0.5 m: 3 m x 1 m)
| cylinder | (0, 0)      | 0.5    |
| wall     | (L/2, t/2)  | 0      |

Padding slots have ``valid == False`` and are ignored by every geometric query.
"""
from __future__ import annotations

import jax
from flax import struct

WALL_SHAPE_ID = 4  # shape id used for boundary walls (after the four SPEC shapes)


@struct.dataclass
class Obstacles:
    shape: jax.Array  # (M,) int32 shape id (index into config.SHAPES, 4 = wall)
    pos: jax.Array  # (M, 2) centre, m
    yaw: jax.Array  # (M,) rad
    half: jax.Array  # (M, 2) rectangle half-extents (hx, hy), local frame
    radius: jax.Array  # (M,) sweep radius
    valid: jax.Array  # (M,) bool

    @property
    def count(self) -> int:
        return self.shape.shape[-1]


@struct.dataclass
class Scene:
    """A static world plus the agents' starts and goals."""

    obstacles: Obstacles
    start_pos: jax.Array  # (A, 2)
    start_yaw: jax.Array  # (A,)
    goal: jax.Array  # (A, 2)
    pool: jax.Array  # (P, 2) points with the start clearance, for re-spawns and new goals
    pool_valid: jax.Array  # (P,) bool
    ok: jax.Array  # () bool: every constraint of the placement was met


@struct.dataclass
class Observation:
    scans: jax.Array  # (A, F, B) frame stack, oldest first, metres in [0, max_range]
    goal: jax.Array  # (A, 2) [distance clipped to (0, goal_clip], signed heading (-pi, pi]]
    vel: jax.Array  # (A, 2) measured [v, w]
    stall: jax.Array  # (A,) s since the goal distance last fell ``lidar.stall_progress`` below its best
    # (0 at every fresh start, restore and new goal; not in the paper: an input only where a network asks)
