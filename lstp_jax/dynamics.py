"""Differential drive with actuator limits, slip noise and exact arc integration (SPEC §3).

The state of the drive is the pair of commanded wheel rim speeds (left, right) in m/s after the
actuator's rate limit. Each step:

1. the policy's command (v, w) becomes wheel targets v -+ w L / 2;
2. each wheel moves towards its target by at most ``wheel_accel_max * dt`` (rate limit);
3. slip: the realised wheel speeds are the commanded ones times (1 + e), e ~ N(0, slip_std)
   clipped to +-slip_clip, per wheel and step, plus a sideways slip velocity
   ~ N(0, lateral_slip_std);
4. the realised (v, w) are integrated exactly over dt along the arc.

Collisions are resolved by ``lstp_jax.env``: the motion is cut at contact by bisection on the
fraction of the step (see ``arc_pose``).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from . import rng
from .config import DynamicsConfig, RobotConfig


def command_from_action(action: jax.Array, v_max: float, w_max: float) -> jax.Array:
    """Policy space -> physical command: v = v_max (tanh a0 + 1) / 2, w = w_max tanh a1."""
    t = jnp.tanh(action)
    return jnp.stack([v_max * (t[..., 0] + 1.0) / 2.0, w_max * t[..., 1]], -1)


def action_from_command(cmd: jax.Array, v_max: float, w_max: float, eps: float = 1e-6) -> jax.Array:
    """Inverse of ``command_from_action`` (commands clipped into the open range)."""
    a0 = jnp.clip(2.0 * cmd[..., 0] / v_max - 1.0, -1 + eps, 1 - eps)
    a1 = jnp.clip(cmd[..., 1] / w_max, -1 + eps, 1 - eps)
    return jnp.stack([jnp.arctanh(a0), jnp.arctanh(a1)], -1)


def wheel_targets(cmd: jax.Array, wheel_separation: float) -> jax.Array:
    """(v, w) -> (left, right) rim speeds."""
    half = 0.5 * wheel_separation * cmd[..., 1]
    return jnp.stack([cmd[..., 0] - half, cmd[..., 0] + half], -1)


def body_velocity(wheels: jax.Array, wheel_separation: float) -> jax.Array:
    """(left, right) rim speeds -> (v, w)."""
    return jnp.stack([(wheels[..., 0] + wheels[..., 1]) / 2.0,
                      (wheels[..., 1] - wheels[..., 0]) / wheel_separation], -1)


def arc_pose(pos: jax.Array, yaw: jax.Array, vel: jax.Array, lateral: jax.Array, dt) -> tuple[jax.Array, jax.Array]:
    """Exact unicycle integration over ``dt`` (may be an array of fractions * dt).

    pos (..., 2), yaw (...), vel (..., 2) = (v, w), lateral (...) sideways speed (m/s, left +).
    """
    v, w = vel[..., 0], vel[..., 1]
    dth = w * dt
    small = jnp.abs(dth) < 1e-6
    # sin(x)/x and (1 - cos x)/x with series near 0, so the straight case is exact too
    safe = jnp.where(small, 1.0, dth)
    sinc = jnp.where(small, 1.0 - dth ** 2 / 6.0, jnp.sin(safe) / safe)
    cosc = jnp.where(small, dth / 2.0 - dth ** 3 / 24.0, (1.0 - jnp.cos(safe)) / safe)
    fwd = v * dt  # body-frame displacement at the start heading, for the arc
    dx_body = fwd * sinc
    dy_body = fwd * cosc
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    # lateral slip: sideways drift at the mid heading
    mid = yaw + dth / 2.0
    lat = lateral * dt
    dx = c * dx_body - s * dy_body - jnp.sin(mid) * lat
    dy = s * dx_body + c * dy_body + jnp.cos(mid) * lat
    new_yaw = yaw + dth
    new_yaw = jnp.arctan2(jnp.sin(new_yaw), jnp.cos(new_yaw))
    return pos + jnp.stack([dx, dy], -1), new_yaw


def drive(key: jax.Array, wheels: jax.Array, cmd: jax.Array, robot: RobotConfig,
          dyn: DynamicsConfig) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Actuator + slip: returns (new commanded wheels (A,2), realised (v, w) (A,2), lateral (A,)).

    ``cmd`` is clipped to the robot's limits first.
    """
    cmd = jnp.stack([jnp.clip(cmd[..., 0], 0.0, robot.v_max), jnp.clip(cmd[..., 1], -robot.w_max, robot.w_max)], -1)
    target = wheel_targets(cmd, dyn.wheel_separation)
    step = dyn.wheel_accel_max * robot.dt
    new_wheels = wheels + jnp.clip(target - wheels, -step, step)
    eps = jnp.clip(dyn.slip_std * rng.normal(key, 1, new_wheels.shape), -dyn.slip_clip, dyn.slip_clip)
    realised = new_wheels * (1.0 + eps)
    lateral = dyn.lateral_slip_std * rng.normal(key, 2, new_wheels.shape[:-1])
    return new_wheels, body_velocity(realised, dyn.wheel_separation), lateral
