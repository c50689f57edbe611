"""``NavEnv``: the batched PhysReplay-Simlab surrogate, composed of the small modules.

gymnax-style pure functions on one environment with A agents (batch with ``jax.vmap``)::

    env = NavEnv(preset("multi-10"))
    state, obs = env.reset(key)
    state, obs, reward, done, info = env.step(key, state, action)   # action (A, 2), policy space

``done = terminated | truncated`` per agent; ``info`` keeps them apart. In training mode a
terminated agent (arrived, collided) is handled by local replay (restore / re-spawn / new goal)
and the environment re-draws the whole scene at ``episode.max_steps`` (truncation). In
evaluation mode (``config.eval_mode()``) nothing is reset: finished agents freeze in place as
static disks and ``info["active"]`` says who is still running.

``batch_reset`` / ``batch_step`` run many environments at once and compute the (costly) scene
re-draw only on steps where some environment needs it (``lax.cond`` outside ``vmap``); this is
what the trainer uses.
"""
from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
from flax import struct

from . import dynamics, reward as reward_mod, sensor
from .config import Config
from .geometry import clearance, footprint_sdf
from .replay import ReplayBuffer, Snapshot, init_buffer, restore_target, select, write
from .scenario import load_scene, pick, sample_scene
from .types import Observation, Scene


@struct.dataclass
class EnvState:
    scene: Scene
    pos: jax.Array  # (A, 2)
    yaw: jax.Array  # (A,)
    wheels: jax.Array  # (A, 2) commanded rim speeds after the rate limit
    vel: jax.Array  # (A, 2) measured (v, w)
    frames: jax.Array  # (A, F, B)
    goal: jax.Array  # (A, 2) current goal
    dist: jax.Array  # (A,) distance to the goal
    t: jax.Array  # () steps since the scene was drawn
    active: jax.Array  # (A,) bool, False once an evaluation trial ended
    collisions: jax.Array  # (A,) int32 collisions since the last fresh start
    buffer: ReplayBuffer
    ep_steps: jax.Array  # (A,) steps of the current agent-episode


def _observe(state: EnvState, lidar_goal_clip: float) -> Observation:
    return Observation(scans=state.frames,
                       goal=sensor.goal_features(state.pos, state.yaw, state.goal, lidar_goal_clip),
                       vel=state.vel)


class NavEnv:
    """The navigation environment for one ``Config`` (optionally a fixed scenario)."""

    def __init__(self, config: Config, scene: Scene | None = None):
        self.config = config.validate()
        self.fixed_scene = scene
        if scene is not None and scene.start_pos.shape[0] != config.world.num_agents:
            import dataclasses
            self.config = dataclasses.replace(
                config, world=dataclasses.replace(config.world, num_agents=int(scene.start_pos.shape[0])))

    @classmethod
    def from_scenario(cls, path: str | Path, config: Config) -> "NavEnv":
        """An environment that always starts from the scene of a JSON scenario file."""
        scene = load_scene(path, config)
        return cls(config, scene)

    @property
    def num_agents(self) -> int:
        return self.config.world.num_agents

    # -- reset ---------------------------------------------------------------------------------
    def sample_scene(self, key: jax.Array) -> Scene:
        if self.fixed_scene is not None:
            return self.fixed_scene
        return sample_scene(key, self.config)

    def reset_to(self, key: jax.Array, scene: Scene) -> tuple[EnvState, Observation]:
        """Start every agent of ``scene`` at its start pose."""
        cfg = self.config
        a = scene.start_pos.shape[0]
        z = sensor.scan(key, scene.start_pos, scene.start_yaw, scene.obstacles, cfg.lidar, cfg.robot.radius)
        frames = sensor.fill_frames(z, cfg.lidar.frames)
        zeros2 = jnp.zeros((a, 2), jnp.float32)
        snap = Snapshot(pos=scene.start_pos, yaw=scene.start_yaw, wheels=zeros2, vel=zeros2, frames=frames)
        state = EnvState(
            scene=scene, pos=scene.start_pos, yaw=scene.start_yaw, wheels=zeros2, vel=zeros2, frames=frames,
            goal=scene.goal, dist=jnp.linalg.norm(scene.goal - scene.start_pos, axis=-1),
            t=jnp.zeros((), jnp.int32), active=jnp.ones((a,), bool),
            collisions=jnp.zeros((a,), jnp.int32),
            buffer=init_buffer(snap, cfg.replay.buffer_len), ep_steps=jnp.zeros((a,), jnp.int32))
        return state, _observe(state, cfg.lidar.goal_clip)

    def reset(self, key: jax.Array) -> tuple[EnvState, Observation]:
        k1, k2 = jax.random.split(key)
        return self.reset_to(k2, self.sample_scene(k1))

    # -- step ----------------------------------------------------------------------------------
    def step(self, key: jax.Array, state: EnvState, action: jax.Array):
        """One control step from a policy-space action (A, 2); auto-resets at ``max_steps``."""
        cmd = dynamics.command_from_action(action, self.config.robot.v_max, self.config.robot.w_max)
        return self.step_command(key, state, cmd)

    def step_command(self, key: jax.Array, state: EnvState, cmd: jax.Array):
        """One control step from physical commands (A, 2) = (v, w); auto-resets at ``max_steps``."""
        k_step, k_reset = jax.random.split(key)
        state, obs, rew, done, info = self.step_core(k_step, state, cmd)
        if self.config.episode.mode == "train":
            fresh, fresh_obs = self.reset(k_reset)
            trunc = info["truncated"][0]
            state = jax.tree.map(lambda n, o: jnp.where(trunc, n, o), fresh, state)
            obs = jax.tree.map(lambda n, o: jnp.where(trunc, n, o), fresh_obs, obs)
        return state, obs, rew, done, info

    def step_core(self, key: jax.Array, state: EnvState, cmd: jax.Array):
        """The step without the scene re-draw at truncation; ``info["final_obs"]`` is its obs."""
        cfg = self.config
        rb, dyn, rw = cfg.robot, cfg.dynamics, cfg.reward
        obs_geo = state.scene.obstacles
        train = cfg.episode.mode == "train"
        k_drive, k_scan, k_spawn = jax.random.split(key, 3)
        active = state.active
        cmd = jnp.where(active[:, None], cmd, 0.0)

        # 1. actuators and slip
        wheels, vel, lateral = dynamics.drive(k_drive, state.wheels, cmd, rb, dyn)
        wheels = jnp.where(active[:, None], wheels, 0.0)
        vel = jnp.where(active[:, None], vel, 0.0)
        lateral = jnp.where(active, lateral, 0.0)

        # 2. motion, cut at contact (bisection on the fraction of the step)
        others = state.pos

        def gap(p):
            d_o = jnp.min(footprint_sdf(p, obs_geo), axis=-1) - rb.radius
            dd = jnp.linalg.norm(p[:, None, :] - others[None, :, :], axis=-1)
            dd = jnp.where(jnp.eye(p.shape[0], dtype=bool), 1e9, dd) - 2 * rb.radius
            return jnp.minimum(d_o, jnp.min(dd, axis=-1))

        g0 = gap(state.pos)
        floor = jnp.minimum(g0, 0.0) - 1e-6  # never deepen an existing overlap

        def pose_at(frac):
            return dynamics.arc_pose(state.pos, state.yaw, vel, lateral, frac * rb.dt)

        p1, y1 = pose_at(jnp.ones_like(state.yaw))
        blocked = gap(p1) < floor

        def bisect(_, lohi):
            lo, hi = lohi
            mid = 0.5 * (lo + hi)
            pm, _ = pose_at(mid)
            ok = gap(pm) >= floor
            return jnp.where(ok, mid, lo), jnp.where(ok, hi, mid)

        lo, _ = jax.lax.fori_loop(0, dyn.collision_bisections, bisect,
                                  (jnp.zeros_like(state.yaw), jnp.ones_like(state.yaw)))
        frac = jnp.where(blocked, lo, 1.0)
        frac = jnp.where(active, frac, 0.0)
        pos, yaw = pose_at(frac)
        vel = jnp.where(blocked[:, None], vel * frac[:, None], vel)

        # 3. events
        c_obs, c_rob = clearance(pos, obs_geo, rb.radius)
        clr = jnp.minimum(c_obs, c_rob)
        collided = active & (clr < rw.collision_distance)
        dist = jnp.linalg.norm(state.goal - pos, axis=-1)
        arrived = active & (dist < rw.arrival_radius) & ~collided
        t = state.t + 1
        truncated = jnp.broadcast_to(t >= cfg.episode.max_steps, arrived.shape)
        terminated = arrived | collided

        # 4. local replay, re-spawn and new goals (training), or freezing (evaluation)
        goal = state.goal
        collisions = state.collisions + collided.astype(jnp.int32)
        restored = jnp.zeros_like(collided)
        respawned = jnp.zeros_like(collided)
        if train:
            rp = cfg.replay
            replay_arrival = arrived & (rp.on_arrival == "replay")
            if rp.enabled:
                respawned = collided & (collisions > rp.max_collisions)
                restored = (collided & ~respawned) | replay_arrival
            else:
                respawned = collided | replay_arrival
            new_goal = arrived & (rp.on_arrival == "new_goal")
            back = restore_target(state.buffer, t)
            pos = jnp.where(restored[:, None], back.pos, pos)
            yaw = jnp.where(restored, back.yaw, yaw)
            wheels = jnp.where(restored[:, None], back.wheels, wheels)
            vel = jnp.where(restored[:, None], back.vel, vel)
            pos, yaw, goal, spawned_ok = self._respawn(k_spawn, state.scene, pos, yaw, goal, respawned, new_goal)
            wheels = jnp.where(respawned[:, None], 0.0, wheels)
            vel = jnp.where(respawned[:, None], 0.0, vel)
            collisions = jnp.where(respawned, 0, collisions)
            active_next = active
        else:
            active_next = active & ~terminated & ~truncated

        # 5. sense at the final poses
        z = sensor.scan(k_scan, pos, yaw, obs_geo, cfg.lidar, rb.radius)
        frames = sensor.push_frame(state.frames, z)
        frames = jnp.where(respawned[:, None, None], sensor.fill_frames(z, cfg.lidar.frames), frames)
        if train:
            frames = jnp.where(restored[:, None, None], back.frames, frames)
        frames = jnp.where(active[:, None, None], frames, state.frames)

        # 6. reward (scan-based terms only for agents whose pose was not reset)
        r = reward_mod.reward(state.dist, dist, z, cmd[:, 1], arrived, collided, cfg.lidar, rw)
        r = jnp.where(active, r, 0.0)
        dist_next = jnp.linalg.norm(goal - pos, axis=-1)

        buffer = state.buffer
        if train:
            snap = Snapshot(pos=pos, yaw=yaw, wheels=wheels, vel=vel, frames=frames)
            buffer = write(buffer, t, snap, restored | respawned)

        ep_steps = state.ep_steps + active.astype(jnp.int32)
        info = {
            "arrived": arrived, "collided": collided, "truncated": truncated & active,
            "terminated": terminated, "clearance": clr, "restored": restored, "respawned": respawned,
            "active": active_next, "ep_steps": ep_steps, "cmd": cmd,
        }
        ep_steps = jnp.where(terminated, 0, ep_steps) if train else ep_steps
        new_state = EnvState(scene=state.scene, pos=pos, yaw=yaw, wheels=wheels, vel=vel, frames=frames,
                             goal=goal, dist=dist_next, t=t, active=active_next, collisions=collisions,
                             buffer=buffer, ep_steps=ep_steps)
        obs = _observe(new_state, cfg.lidar.goal_clip)
        done = terminated | truncated
        info["final_obs"] = obs
        return new_state, obs, r, done, info

    def _respawn(self, key, scene: Scene, pos, yaw, goal, respawn, new_goal):
        """Sequentially (over agents) re-draw starts for ``respawn`` and goals for both masks."""
        w = self.config.world
        pool, pool_valid = scene.pool, scene.pool_valid
        sep2, far2 = w.start_separation ** 2, w.min_goal_distance ** 2
        a = pos.shape[0]
        keys = jax.random.split(key, a * 3).reshape(a, 3, -1)

        def body(carry, i):
            pos, yaw, goal, ok_all = carry
            k1, k2, k3 = keys[i]
            others = jnp.arange(a) != i
            d_agents = jnp.sum((pool[:, None, :] - pos[None]) ** 2, -1)  # (P, A)
            avail = pool_valid & jnp.all(jnp.where(others[None], d_agents >= sep2, True), -1)
            idx, ok_s = pick(k1, avail)
            new_p = jnp.where(respawn[i], pool[idx], pos[i])
            new_y = jnp.where(respawn[i], jax.random.uniform(k2, (), minval=-jnp.pi, maxval=jnp.pi), yaw[i])
            d_goals = jnp.sum((pool[:, None, :] - goal[None]) ** 2, -1)
            avail_g = (pool_valid & (jnp.sum((pool - new_p) ** 2, -1) >= far2)
                       & jnp.all(jnp.where(others[None], d_goals >= sep2, True), -1))
            gidx, ok_g = pick(k3, avail_g)
            need_goal = respawn[i] | new_goal[i]
            new_g = jnp.where(need_goal, pool[gidx], goal[i])
            ok = ok_all & (~respawn[i] | ok_s) & (~need_goal | ok_g)
            return (pos.at[i].set(new_p), yaw.at[i].set(new_y), goal.at[i].set(new_g), ok), None

        (pos, yaw, goal, ok), _ = jax.lax.scan(body, (pos, yaw, goal, jnp.asarray(True)), jnp.arange(a))
        return pos, yaw, goal, ok

    # -- many environments -------------------------------------------------------------------
    def batch_reset(self, key: jax.Array, num_envs: int) -> tuple[EnvState, Observation]:
        return jax.vmap(self.reset)(jax.random.split(key, num_envs))

    def batch_step(self, key: jax.Array, state: EnvState, action: jax.Array):
        """``step`` over a batch of environments (action (E, A, 2)); the scene re-draw of
        truncated environments is only computed on steps where one needs it."""
        cmd = dynamics.command_from_action(action, self.config.robot.v_max, self.config.robot.w_max)
        return self.batch_step_command(key, state, cmd)

    def batch_step_command(self, key: jax.Array, state: EnvState, cmd: jax.Array):
        num_envs = cmd.shape[0]
        k_step, k_reset = jax.random.split(key)
        state, obs, rew, done, info = jax.vmap(self.step_core)(jax.random.split(k_step, num_envs), state, cmd)
        if self.config.episode.mode != "train":
            return state, obs, rew, done, info
        trunc = info["truncated"][:, 0] | (state.t >= self.config.episode.max_steps)

        def redraw(args):
            state, obs = args
            fresh, fresh_obs = self.batch_reset(k_reset, num_envs)
            sel = lambda n, o: jnp.where(trunc.reshape((-1,) + (1,) * (o.ndim - 1)), n, o)
            return jax.tree.map(sel, fresh, state), jax.tree.map(sel, fresh_obs, obs)

        state, obs = jax.lax.cond(jnp.any(trunc), redraw, lambda args: args, (state, obs))
        return state, obs, rew, done, info
