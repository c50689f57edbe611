"""Open-loop rollouts shared by ``pybullet_check.fidelity`` and ``pybullet_check.calibrate``:
command sequences, one PyBullet robot on an empty floor, the surrogate's drive model under the
same commands, and the pose error between two trajectories.

The surrogate is exactly ``lstp_jax.dynamics.drive`` (actuator rate limit + slip) and
``lstp_jax.dynamics.arc_pose`` (exact arc) per control step -- what ``NavEnv.step_command`` does
away from obstacles -- jitted once with the dynamics parameters traced, so a fit over them does
not recompile.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from lstp_jax import dynamics
from lstp_jax.config import Config, DynamicsConfig, RobotConfig

from .robot import RobotParams
from .world import BulletWorld, SceneArrays


@dataclass(frozen=True)
class SequenceArgs:
    """The flags that ``python -m pybullet_check.fidelity`` and ``.calibrate`` share: the command
    sequences both simulators drive and the report."""

    seconds: float = 10.0
    """length of every sequence (s)"""
    seed: int = 0
    """seed of the random sequences"""
    json: Optional[str] = None
    """also write the full report (every number) here"""
    no_progress: bool = False
    """no progress bar"""


# ------------------------------------------------------------------------------------------
# command sequences
# ------------------------------------------------------------------------------------------
def straight(seconds: float, dt: float, v: float = 1.0) -> np.ndarray:
    return np.tile([v, 0.0], (int(round(seconds / dt)), 1))


def rotate(seconds: float, dt: float, w: float = math.pi) -> np.ndarray:
    return np.tile([0.0, w], (int(round(seconds / dt)), 1))


def random_commands(seconds: float, dt: float, rng: np.random.Generator, v_max: float = 1.0,
                    w_max: float = math.pi, hold: tuple[float, float] = (0.5, 2.0)) -> np.ndarray:
    """Piecewise-constant (v, w), each held for U(hold) seconds."""
    n = int(round(seconds / dt))
    out = []
    while len(out) < n:
        k = max(1, int(round(rng.uniform(*hold) / dt)))
        out += [[rng.uniform(0.0, v_max), rng.uniform(-w_max, w_max)]] * k
    return np.asarray(out[:n], np.float64)


def standard_sequences(seconds: float, dt: float, n_random: int, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    seqs = {"straight": straight(seconds, dt), "rotate": rotate(seconds, dt)}
    for i in range(n_random):
        seqs[f"random{i}"] = random_commands(seconds, dt, rng)
    return seqs


# ------------------------------------------------------------------------------------------
# PyBullet
# ------------------------------------------------------------------------------------------
def empty_scene(start=(0.0, 0.0, 0.0)) -> SceneArrays:
    z = np.zeros((0,))
    return SceneArrays(shape=np.zeros(0, int), pos=np.zeros((0, 2)), yaw=z, half=np.zeros((0, 2)), radius=z,
                       start_pos=np.array([start[:2]], np.float64), start_yaw=np.array([start[2]], np.float64),
                       goal=np.array([[1e3, 0.0]]))


def bullet_rollout(cmds: np.ndarray, cfg: Config, params: RobotParams = RobotParams(),
                   start=(0.0, 0.0, 0.0)) -> dict:
    """PyBullet poses (T+1, 3) = (x, y, yaw) and measured (v, w) (T, 2) under ``cmds`` (T, 2)."""
    w = BulletWorld(empty_scene(start), cfg, params)
    try:
        pos, yaw = w.poses()
        poses = [[pos[0, 0], pos[0, 1], yaw[0]]]
        vel = []
        for c in np.asarray(cmds, np.float64):
            w.step(c[None])
            pos, yaw = w.poses()
            poses.append([pos[0, 0], pos[0, 1], yaw[0]])
            vel.append(w.velocities(yaw)[1][0])
        return {"pose": np.asarray(poses), "vel": np.asarray(vel)}
    finally:
        w.close()


# ------------------------------------------------------------------------------------------
# the surrogate
# ------------------------------------------------------------------------------------------
def dyn_vector(dyn: DynamicsConfig) -> np.ndarray:
    """(wheel_accel_max, slip_std, slip_clip, lateral_slip_std, wheel_separation)."""
    return np.array([dyn.wheel_accel_max, dyn.slip_std, dyn.slip_clip, dyn.lateral_slip_std, dyn.wheel_separation],
                    np.float32)


@partial(jax.jit, static_argnames=("robot", "noisy"))
def _rollout(cmds, keys, dvec, scale, start, robot: RobotConfig, noisy: bool = True):
    """Surrogate poses (N, T+1, 3) and rate-limited wheel commands (N, T, 2) of N command
    sequences ``cmds`` (N, T, 2) x ``scale`` with per-step keys (N, T, 2); ``cmds`` (T, 2): one
    sequence for every key row. ``dvec`` see ``dyn_vector`` (traced), ``start`` (3,) the start pose."""
    dyn = DynamicsConfig(wheel_accel_max=dvec[0], slip_std=dvec[1], slip_clip=dvec[2], lateral_slip_std=dvec[3],
                         wheel_separation=dvec[4])

    def one(c, ks):
        def f(carry, xs):
            wheels, pos, yaw = carry
            cmd, k = xs
            k = k if noisy else jax.random.PRNGKey(0)
            wheels, vel, lat = dynamics.drive(k, wheels, cmd[None] * scale, robot, dyn)
            pos, yaw = dynamics.arc_pose(pos, yaw, vel, lat, robot.dt)
            return (wheels, pos, yaw), (jnp.concatenate([pos[0], yaw]), wheels[0])

        init = (jnp.zeros((1, 2)), start[None, :2], start[2:3])
        _, (poses, wheels) = jax.lax.scan(f, init, (c, ks))
        return jnp.concatenate([start[None], poses], 0), wheels

    return jax.vmap(one, in_axes=(None if cmds.ndim == 2 else 0, 0))(cmds, keys)


def surrogate_rollout(cmds: np.ndarray, cfg: Config, seeds: int = 1, seed: int = 0, start=(0.0, 0.0, 0.0),
                      dyn: DynamicsConfig | None = None) -> np.ndarray:
    """Surrogate poses (S, T+1, 3) of one sequence ``cmds`` (T, 2) for ``seeds`` slip-noise
    seeds (noise as ``cfg.dynamics``, or ``dyn``)."""
    dyn = cfg.dynamics if dyn is None else dyn
    t = len(cmds)
    keys = jax.vmap(lambda s: jax.random.split(jax.random.fold_in(jax.random.PRNGKey(seed), s), t))(jnp.arange(seeds))
    out, _ = _rollout(jnp.asarray(cmds, jnp.float32), keys, jnp.asarray(dyn_vector(dyn)), jnp.float32(1.0),
                      jnp.asarray(start, jnp.float32),
                      cfg.robot)
    return np.asarray(out, np.float64)


def surrogate_batch(cmds: np.ndarray, cfg: Config, accel: float, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free surrogate poses (N, T+1, 3) and wheel commands (N, T, 2) of N sequences
    (N, T, 2) with ``wheel_accel_max = accel`` and the commands scaled by ``scale``."""
    n, t = np.shape(cmds)[:2]
    dyn = cfg.dynamics
    dvec = jnp.asarray([accel, 0.0, dyn.slip_clip, 0.0, dyn.wheel_separation], jnp.float32)
    keys = jnp.broadcast_to(jax.random.PRNGKey(0), (n, t, 2))
    p, w = _rollout(jnp.asarray(cmds, jnp.float32), keys, dvec, jnp.float32(scale), jnp.zeros(3, jnp.float32),
                    cfg.robot, noisy=False)
    return np.asarray(p, np.float64), np.asarray(w, np.float64)


# ------------------------------------------------------------------------------------------
# errors
# ------------------------------------------------------------------------------------------
def wrap(a: np.ndarray) -> np.ndarray:
    """Angles (rad) wrapped to (-pi, pi] (numpy)."""
    return np.angle(np.exp(1j * np.asarray(a)))


def pose_errors(ref: np.ndarray, test: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(position error (..., T+1) m, heading error (..., T+1) rad, wrapped) of test vs ref."""
    pe = np.linalg.norm(test[..., :2] - ref[..., :2], axis=-1)
    he = wrap(test[..., 2] - ref[..., 2])
    return pe, he
