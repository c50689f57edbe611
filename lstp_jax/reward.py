"""Goal, heading-stability (HS) and conventional obstacle rewards (SPEC §5), and the optional
right-hand passing norm, swept-corridor price and robot time-to-collision price (not in the paper;
off by default)."""
from __future__ import annotations

import jax
import jax.numpy as jnp

from .config import LidarConfig, RewardConfig
from .sensor import beam_angles


def hs_weights(w_cmd: jax.Array, lidar: LidarConfig, rw: RewardConfig) -> jax.Array:
    """Gaussian beam weights centred on the predicted heading w * hs_tau (normalisation: see
    ``RewardConfig.hs_normalisation``).

    w_cmd (A,) angular speed; returns (A, B). sigma = hs_sigma * fov.
    """
    ang = beam_angles(lidar)
    mu = w_cmd[..., None] * rw.hs_tau
    sig = rw.hs_sigma * lidar.fov
    g = jnp.exp(-0.5 * ((ang - mu) / sig) ** 2)
    if rw.hs_normalisation == "one_sided":  # a one-sided kernel over the beams, mirrored
        offsets = ang - ang[0]  # 0, spacing, 2 spacing, ...
        norm = jnp.sum(jnp.exp(-0.5 * (offsets / sig) ** 2))
        return rw.hs_weight_sum * g / norm
    return rw.hs_weight_sum * g / jnp.sum(g, axis=-1, keepdims=True)


def goal_measure(dist: jax.Array, heading: jax.Array, rw: RewardConfig) -> jax.Array:
    """What the goal term measures progress on: ||[d, psi]|| (``distance_angle``, and ``geodesic``
    where the environment has no geodesic value: ``NavEnv._finish``) or d."""
    if rw.progress in ("distance_angle", "geodesic"):
        return jnp.sqrt(dist ** 2 + heading ** 2)
    return dist


def proximity_penalty(z: jax.Array, lidar: LidarConfig, rw: RewardConfig) -> jax.Array:
    """-proximity_coef (proximity_distance - min z) when min z < proximity_distance, else 0."""
    zmin = jnp.min(z, axis=-1)
    return jnp.where(zmin < rw.proximity_distance, -rw.proximity_coef * (rw.proximity_distance - zmin), 0.0)


def obstacle_reward(z: jax.Array, w_cmd: jax.Array, lidar: LidarConfig, rw: RewardConfig) -> jax.Array:
    """r_c without the collision case: HS (with proximity) or conventional (proximity only)."""
    prox = proximity_penalty(z, lidar, rw)
    if rw.obstacle_reward == "conventional":
        return prox
    w = hs_weights(w_cmd, lidar, rw)
    hs = -rw.hs_coef * jnp.sum(w * (lidar.max_range - z), axis=-1)
    return hs + prox


def reward(dist_prev: jax.Array, dist_now: jax.Array, z: jax.Array, w_cmd: jax.Array,
           arrived: jax.Array, collided: jax.Array, lidar: LidarConfig, rw: RewardConfig) -> jax.Array:
    """R = r_g + r_c per agent; only r_arrival on the arrival step; r_collision on collision.
    Every other step also pays the optional time price -``time_coef`` (0 in the paper).

    ``dist_prev`` / ``dist_now``: the goal measure (``goal_measure``) before and after the step.
    """
    r_g = rw.w_goal * (dist_prev - dist_now)
    r_c = jnp.where(collided, rw.r_collision, obstacle_reward(z, w_cmd, lidar, rw) - rw.time_coef)
    return jnp.where(arrived, rw.r_arrival, r_g + r_c)


def _relative_motion(pos: jax.Array, vel_world: jax.Array):
    """Pairwise (i, j) motion of robot j relative to robot i: position p and velocity u (A, A, 2),
    and the products p.u and u.u (A, A)."""
    p = pos[None, :, :] - pos[:, None, :]
    u = vel_world[None, :, :] - vel_world[:, None, :]
    return p, u, jnp.sum(p * u, -1), jnp.sum(u * u, -1)


def passing_penalty(pos: jax.Array, yaw: jax.Array, vel_world: jax.Array, rw: RewardConfig,
                    mask: jax.Array | None = None) -> jax.Array:
    """The right-hand passing norm: -pass_coef for each other robot j that is within
    ``pass_distance`` of robot i, ahead of it (positive along i's heading), closing in, and whose
    closest-approach point at the current velocities lies on i's right, or on its left by less than
    ``pass_width`` (signed distance from i's heading line, left +). pos (A, 2), yaw (A,),
    vel_world (A, 2) world-frame velocities; ``mask`` (A,) robots that count as others (default
    all). Returns (A,) <= 0; 0 when ``pass_coef`` is 0."""
    a = pos.shape[0]
    p, u, pu, uu = _relative_motion(pos, vel_world)
    head = jnp.stack([jnp.cos(yaw), jnp.sin(yaw)], -1)[:, None, :]
    miss = p - (pu / jnp.maximum(uu, 1e-12))[..., None] * u  # j relative to i at the closest approach
    left_of_line = head[..., 0] * miss[..., 1] - head[..., 1] * miss[..., 0]  # signed, left +
    priced_side = left_of_line < rw.pass_width  # on the right, or too narrowly on the left
    ahead = jnp.sum(p * head, -1) > 0.0
    near = jnp.sum(p * p, -1) < rw.pass_distance ** 2
    other = ~jnp.eye(a, dtype=bool)
    if mask is not None:
        other = other & mask[None, :]
    count = jnp.sum(other & near & ahead & (pu < 0.0) & (uu > 1e-12) & priced_side, axis=-1)
    return -rw.pass_coef * count.astype(jnp.float32)


def corridor_penalty(z: jax.Array, speed: jax.Array, lidar: LidarConfig, rw: RewardConfig,
                     radius: float) -> jax.Array:
    """The swept-corridor price: -corridor_coef * max over beams of clip(1 - s / (speed * horizon),
    0, 1), where s is the distance the robot, driving straight along its heading, covers until its
    body (a disk of ``radius``) comes within ``corridor_margin`` of the beam's return point (0 when
    it already is; no price for a point the inflated body would not touch, or a max-range reading).

    z (A, B) ranges, speed (A,) forward speed (m/s). Returns (A,) <= 0; 0 when the coefficient is 0
    or the robot stands."""
    ang = beam_angles(lidar)
    x, y = z * jnp.cos(ang), z * jnp.sin(ang)
    reach = radius + rw.corridor_margin
    half = jnp.sqrt(jnp.maximum(reach ** 2 - y ** 2, 0.0))  # half-chord of the inflated disk at |y|
    hit = (jnp.abs(y) < reach) & (x + half > 0.0) & (z < lidar.max_range)
    s = jnp.maximum(x - half, 0.0)
    look = jnp.maximum(speed, 0.0)[..., None] * rw.corridor_horizon
    close = jnp.clip(1.0 - s / jnp.maximum(look, 1e-9), 0.0, 1.0)
    close = jnp.where(hit & (look > 0.0), close, 0.0)
    return -rw.corridor_coef * jnp.max(close, axis=-1)


def time_to_contact(pos: jax.Array, vel_world: jax.Array, reach: float) -> jax.Array:
    """Pairwise time (s) until robot j's centre comes within ``reach`` of robot i's, both moving on at
    their current world-frame velocities: the smaller root t >= 0 of |p + u t| = reach with p, u
    j's position and velocity relative to i. 0 where the two are already within ``reach``, inf where
    they never come that close (moving apart, or passing wide). pos, vel_world (A, 2); returns
    (A, A), symmetric, inf on the diagonal."""
    a = pos.shape[0]
    p, _, pu, uu = _relative_motion(pos, vel_world)
    c = jnp.sum(p * p, -1) - reach ** 2
    disc = pu * pu - uu * c  # quarter discriminant of uu t^2 + 2 pu t + c = 0
    closing = (pu < 0.0) & (disc >= 0.0) & (uu > 1e-12)
    t = (-pu - jnp.sqrt(jnp.maximum(disc, 0.0))) / jnp.maximum(uu, 1e-12)
    t = jnp.where(c <= 0.0, 0.0, jnp.where(closing, jnp.maximum(t, 0.0), jnp.inf))
    return jnp.where(jnp.eye(a, dtype=bool), jnp.inf, t)


def ttc_penalty(pos: jax.Array, vel_world: jax.Array, rw: RewardConfig, radius: float,
                mask: jax.Array | None = None) -> jax.Array:
    """The robot time-to-collision price: -ttc_coef * clip(1 - t / ttc_horizon, 0, 1) with t the
    shortest time until another robot's body (a disk of ``radius``, as this one's) comes within
    ``ttc_margin`` of this robot's body at the current velocities (``time_to_contact`` with reach
    2 radius + ttc_margin). pos, vel_world (A, 2); ``mask`` (A,) robots that count as others (default
    all). Returns (A,) <= 0; 0 when the coefficient is 0 or no robot is on a collision course."""
    t = time_to_contact(pos, vel_world, 2.0 * radius + rw.ttc_margin)
    if mask is not None:
        t = jnp.where(mask[None, :], t, jnp.inf)
    close = jnp.clip(1.0 - jnp.min(t, axis=-1) / rw.ttc_horizon, 0.0, 1.0)
    return -rw.ttc_coef * close
