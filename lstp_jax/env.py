"""``NavEnv``: the batched PhysReplay-Simlab surrogate, composed of the small modules.

gymnax-style pure functions on one environment with A agents (batch with ``jax.vmap``)::

    env = NavEnv(preset("multi-10"))
    state, obs = env.reset(key)
    state, obs, reward, done, info = env.step(key, state, action)   # action (A, 2), policy space

``done = terminated | truncated`` per agent; ``info`` keeps them apart. In training mode a
terminated agent (arrived, collided) is handled by local replay (restore / re-spawn / new goal)
and the environment re-draws the whole scene at ``episode.max_steps`` (truncation). In
evaluation mode (``config.eval_mode()``) nothing is reset: finished agents freeze in place as
static disks and ``info["active"]`` says who is still running. With ``episode.static_fraction``
> 0 a training scene starts some robots inactive: they stand still as static disks until the
scene is re-drawn, with no reward, arrival or collision of their own.

Every step's ``info`` also says what each collision hit (``contact_info``): ``hit_kind``
(``HIT_KINDS``: 0 none, 1 robot, 2 obstacle, 3 wall), ``hit_index`` (the other robot's agent
index or the obstacle's slot in ``scene.obstacles``; -1 when none), ``hit_speed`` (m/s, the
norm of the relative velocity), ``hit_closing_speed`` (m/s, its component along the contact
direction; > 0 approaching) and ``hit_bearing`` (rad, direction of the contact in the robot's
frame, 0 = dead ahead, > 0 to the left; ``hit_direction`` (A, 2) the world-frame vector to the
contact), set where ``info["collided"]``. They are outputs only:
nothing else in the step depends on them.

``batch_reset`` / ``batch_step`` run many environments at once; ``batch_step`` is
``jax.vmap`` of the very step of one environment (``_step``: ``_move`` -> ``_respawn`` ->
``_finish``, which pass a ``Moved``), whose costly rare branches (re-spawn draws, scene
re-draw) run only on steps where some environment needs them (``lstp_jax.batching`` hoists the
condition out of the ``vmap``); this is what the trainer uses.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
from flax import struct

from . import dynamics, geodesic, reward as reward_mod, rng, sensor
from .batching import cond_any, lazy_where
from .config import Config, LidarConfig
from .geometry import clearance, disk_gap, footprint_sdf, nearest_point
from .replay import ReplayBuffer, Snapshot, init_buffer, restore_target, write
from .scenario import load_scenario, sample_scene
from .types import WALL_SHAPE_ID, Obstacles, Observation, Scene

HIT_NONE, HIT_ROBOT, HIT_OBSTACLE, HIT_WALL = 0, 1, 2, 3
HIT_KINDS = ("none", "robot", "obstacle", "wall")
"""``info["hit_kind"]`` codes: what a collision hit (index = code)."""


def _zero_invalid(cmd: jax.Array, given: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(``cmd`` with a zero command for every agent whose ``given`` action or command (..., 2)
    has a non-finite entry, those agents)."""
    bad = ~jnp.all(jnp.isfinite(given), -1)
    return jnp.where(bad[..., None], 0.0, cmd), bad


def _check_finite(checkify, prefix: str, tree) -> None:
    """checkify.check that every floating leaf of ``tree`` is finite, naming the leaf."""
    for path, leaf in jax.tree_util.tree_leaves_with_path(tree):
        if jnp.issubdtype(jnp.asarray(leaf).dtype, jnp.floating):
            name = prefix + jax.tree_util.keystr(path).replace("['", ".").replace("']", "")
            checkify.check(jnp.all(jnp.isfinite(leaf)), f"non-finite {name}")


def contact_info(pos: jax.Array, yaw: jax.Array, vel_xy: jax.Array, obs: Obstacles,
                 robot_radius: float) -> dict:
    """What each robot's disk is closest to, the contact of a collision: dict of (A,) arrays.

    ``kind`` (``HIT_ROBOT`` / ``HIT_OBSTACLE`` / ``HIT_WALL``: the nearest of the clearances that
    ``lstp_jax.geometry.clearance`` takes the minimum of; a robot on a tie), ``index`` (the other
    robot's index or the obstacle's slot in ``obs``), ``gap`` (m, that clearance), ``bearing``
    (rad in (-pi, pi], direction from the robot's centre to the other robot's centre or to the
    nearest point of the footprint, in the robot's frame: 0 ahead, > 0 left), ``speed`` (m/s,
    |v_i - v_j|, world-frame velocities ``vel_xy`` (A, 2); 0 for an obstacle) and
    ``closing_speed`` (m/s, (v_i - v_j) . unit contact direction: > 0 approaching); ``direction``
    (A, 2): the world-frame vector from the centre to the other centre / the nearest point (its
    angle minus the yaw is ``bearing``; XLA's vectorised arctan2 / sin / cos can differ in the
    last bits with the batch width, so ``lstp_jax.evaluate`` takes the angle on the host from
    this vector and the yaw, which are bit-identical whatever the batching)."""
    a = pos.shape[0]
    big = jnp.float32(1e9)
    dx = pos[None, :, 0] - pos[:, None, 0]  # (i, j): other j minus self i
    dy = pos[None, :, 1] - pos[:, None, 1]
    dd = jnp.where(jnp.eye(a, dtype=bool), big, dx * dx + dy * dy)
    j_rob = jnp.argmin(dd, axis=-1)
    g_rob = jnp.sqrt(jnp.take_along_axis(dd, j_rob[:, None], -1)[:, 0]) - 2.0 * robot_radius
    if obs.count > 0:
        sdf = footprint_sdf(pos, obs) - robot_radius  # (A, M)
        j_obs = jnp.argmin(sdf, axis=-1)
        g_obs = jnp.take_along_axis(sdf, j_obs[:, None], -1)[:, 0]
        near = jnp.take_along_axis(nearest_point(pos, obs), j_obs[:, None, None], 1)[:, 0]  # (A, 2)
        wall = obs.shape[j_obs] == WALL_SHAPE_ID
    else:
        j_obs = jnp.zeros((a,), jnp.int32)
        g_obs = jnp.full((a,), big)
        near = pos
        wall = jnp.zeros((a,), bool)
    robot = g_rob <= g_obs
    kind = jnp.where(robot, HIT_ROBOT, jnp.where(wall, HIT_WALL, HIT_OBSTACLE)).astype(jnp.int32)
    index = jnp.where(robot, j_rob, j_obs).astype(jnp.int32)
    target = jnp.where(robot[:, None], pos[j_rob], near)
    d = target - pos
    dn = jnp.sqrt(jnp.sum(d * d, -1))
    bearing = jnp.arctan2(d[:, 1], d[:, 0]) - yaw
    bearing = jnp.arctan2(jnp.sin(bearing), jnp.cos(bearing))
    rel = vel_xy - jnp.where(robot[:, None], vel_xy[j_rob], 0.0)
    speed = jnp.sqrt(jnp.sum(rel * rel, -1))
    closing = jnp.sum(rel * d, -1) / jnp.maximum(dn, 1e-9)
    return {"kind": kind, "index": index, "gap": jnp.where(robot, g_rob, g_obs), "bearing": bearing,
            "direction": d, "speed": speed, "closing_speed": closing}


def world_velocity(vel: jax.Array, lateral: jax.Array, yaw: jax.Array) -> jax.Array:
    """World-frame velocity (A, 2) of body speeds (v forward, ``lateral`` to the left) at ``yaw``."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    v = vel[..., 0]
    return jnp.stack([v * c - lateral * s, v * s + lateral * c], -1)


@struct.dataclass
class EnvState:
    scene: Scene
    pos: jax.Array  # (A, 2)
    yaw: jax.Array  # (A,)
    wheels: jax.Array  # (A, 2) commanded rim speeds after the rate limit
    vel: jax.Array  # (A, 2) measured (v, w)
    frames: jax.Array  # (A, H, B) scan history, oldest first, H = lidar.history (the stack is every
    # lidar.frame_stride-th of them: ``sensor.stack_of``; H = F at the spec's stride 1)
    goal: jax.Array  # (A, 2) current goal
    dist: jax.Array  # (A,) distance to the goal
    t: jax.Array  # () steps since the scene was drawn
    active: jax.Array  # (A,) bool, False once an evaluation trial ended
    collisions: jax.Array  # (A,) int32 collisions since the last fresh start
    buffer: ReplayBuffer
    ep_steps: jax.Array  # (A,) steps of the current agent-episode
    best_dist: jax.Array  # (A,) the goal distance at the last stall-clock restart (``Observation.stall``)
    stall: jax.Array  # (A,) int32 steps since the goal distance last fell lidar.stall_progress below best_dist
    # the goal term's geodesic fields (``reward.progress = "geodesic"``, training; ``lstp_jax.geodesic``),
    # (A, 1, 1) otherwise: the field of each agent, the goal it is for (``geodesic.NO_GOAL``: none yet), the
    # steps the agent has waited for a field of its current goal
    geo_field: jax.Array  # (A, ny, nx) float32
    geo_goal: jax.Array  # (A, 2)
    geo_wait: jax.Array  # (A,) int32


@struct.dataclass
class Hit:
    """What each agent's collision of this step hit (``contact_info`` where ``collided``, else
    ``HIT_NONE`` / -1 / 0): the ``hit_*`` fields of the step's ``info`` (``as_info``)."""

    kind: jax.Array  # (A,) int32 ``HIT_KINDS`` code
    index: jax.Array  # (A,) int32 other robot's index / obstacle slot, -1 when none
    speed: jax.Array  # (A,) m/s
    closing_speed: jax.Array  # (A,) m/s
    bearing: jax.Array  # (A,) rad, robot frame
    direction: jax.Array  # (A, 2) world-frame vector to the contact

    @classmethod
    def where(cls, collided: jax.Array, contact: dict) -> "Hit":
        """``contact`` (of ``contact_info``) for the agents that ``collided``, nothing for the others."""
        zero = lambda k: jnp.where(collided, contact[k], 0.0)
        return cls(kind=jnp.where(collided, contact["kind"], HIT_NONE), index=jnp.where(collided, contact["index"], -1),
                   speed=zero("speed"), closing_speed=zero("closing_speed"), bearing=zero("bearing"),
                   direction=jnp.where(collided[:, None], contact["direction"], 0.0))

    def as_info(self) -> dict:
        return {"hit_" + f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


@struct.dataclass
class Moved:
    """One environment's step after the motion, the events and the local replay (``_move``),
    before the re-spawn / new-goal draws (``_respawn``) and the sensing and reward (``_finish``).
    Per agent (leading axis A) unless said."""

    pos: jax.Array  # (A, 2) pose after the motion (restored / to be re-spawned in training)
    yaw: jax.Array  # (A,)
    wheels: jax.Array  # (A, 2)
    vel: jax.Array  # (A, 2)
    goal: jax.Array  # (A, 2)
    collisions: jax.Array  # (A,) int32 collisions since the last fresh start
    restored: jax.Array  # (A,) bool: put back to a replay-buffer state
    respawned: jax.Array  # (A,) bool: needs a new start (and goal)
    new_goal: jax.Array  # (A,) bool: needs a new goal
    back_frames: jax.Array  # (A, H, B) scan history of the replay target (training), else the old frames
    arrived: jax.Array  # (A,) bool
    collided: jax.Array  # (A,) bool
    truncated: jax.Array  # (A,) bool
    terminated: jax.Array  # (A,) bool
    clr: jax.Array  # (A,) clearance at the pose reached, m
    measure: jax.Array  # (A,) goal measure at the pose reached (before replay)
    geo_measure: jax.Array  # (A,) the geodesic goal measure there (``geodesic.measure``; 0 when off)
    geo_ok: jax.Array  # (A,) bool: it has a value (False when off)
    t: jax.Array  # () steps since the scene was drawn, this step included
    cmd: jax.Array  # (A, 2) the command applied (zero for inactive agents)
    k_scan: jax.Array  # key of the LiDAR noise
    k_spawn: jax.Array  # key of the re-spawn / new-goal draws
    hit: Hit


def _observe(state: EnvState, lidar: LidarConfig, dt: float) -> Observation:
    return Observation(scans=sensor.stack_of(state.frames, lidar.frame_stride),
                       goal=sensor.goal_features(state.pos, state.yaw, state.goal, lidar.goal_clip),
                       vel=state.vel, stall=state.stall.astype(jnp.float32) * dt)


class NavEnv:
    """The navigation environment for one ``Config`` (optionally a fixed scenario)."""

    def __init__(self, config: Config, scene: Scene | None = None):
        self.config = config.validate()
        self.fixed_scene = scene
        if scene is not None and scene.start_pos.shape[0] != config.world.num_agents:
            self.config = dataclasses.replace(
                config, world=dataclasses.replace(config.world, num_agents=int(scene.start_pos.shape[0])))

    @classmethod
    def from_scenario(cls, path: str | Path, config: Config) -> "NavEnv":
        """An environment that always starts from the scene of a JSON scenario file, in ``config``
        with the file's world (its ``arena`` and number of agents)."""
        scene, config = load_scenario(path, config)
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
        frames = sensor.fill_frames(z, cfg.lidar.history)
        zeros2 = jnp.zeros((a, 2), jnp.float32)
        snap = Snapshot(pos=scene.start_pos, yaw=scene.start_yaw, wheels=zeros2, vel=zeros2, frames=frames)
        dist = jnp.linalg.norm(scene.goal - scene.start_pos, axis=-1)
        active = jnp.ones((a,), bool)
        if self.static_robots_on:
            active = jax.random.uniform(jax.random.fold_in(key, 11), (a,)) >= cfg.episode.static_fraction
        state = EnvState(
            scene=scene, pos=scene.start_pos, yaw=scene.start_yaw, wheels=zeros2, vel=zeros2, frames=frames,
            goal=scene.goal, dist=dist, t=jnp.zeros((), jnp.int32), active=active,
            collisions=jnp.zeros((a,), jnp.int32),
            buffer=init_buffer(snap, cfg.replay.buffer_len), ep_steps=jnp.zeros((a,), jnp.int32),
            best_dist=dist, stall=jnp.zeros((a,), jnp.int32), **self._no_fields(a))
        return state, _observe(state, cfg.lidar, cfg.robot.dt)

    @property
    def static_robots_on(self) -> bool:
        """Whether training scenes stand some robots still for the whole scene (``episode.static_fraction``)."""
        return self.config.episode.mode == "train" and self.config.episode.static_fraction > 0

    @property
    def geodesic_on(self) -> bool:
        """Whether the goal term reads geodesic fields (``reward.progress``, training mode only)."""
        return self.config.reward.progress == "geodesic" and self.config.episode.mode == "train"

    def _no_fields(self, a: int) -> dict:
        """The ``geo_*`` fields of a fresh start: no field yet (``_refresh_fields`` makes them)."""
        ny, nx = geodesic.grid_of(self.config).shape if self.geodesic_on else (1, 1)  # orbax saves no empty arrays
        return dict(geo_field=jnp.zeros((a, ny, nx), jnp.float32), geo_goal=jnp.full((a, 2), geodesic.NO_GOAL, jnp.float32),
                    geo_wait=jnp.zeros((a,), jnp.int32))

    def _refresh_fields(self, state: EnvState) -> EnvState:
        """Geodesic fields for the agents whose goal changed, ``reward.geodesic_budget`` per step
        (shared by a ``jax.vmap`` batch: ``geodesic.refresh``); the state unchanged when off."""
        if not self.geodesic_on:
            return state
        field, goal, wait = geodesic.refresh(state.scene.obstacles, state.goal, state.geo_field, state.geo_goal,
                                             state.geo_wait, self.config.reward.geodesic_budget,
                                             geodesic.grid_of(self.config))
        return state.replace(geo_field=field, geo_goal=goal, geo_wait=wait)

    def _geo_measure(self, state: EnvState, pos: jax.Array, yaw: jax.Array) -> tuple[jax.Array, jax.Array]:
        """The geodesic goal measure of ``state``'s fields at a pose, and whether it has a value (its
        field is for the current goal and the lookup hit); (zeros, False) when off."""
        if not self.geodesic_on:
            return jnp.zeros_like(yaw), jnp.zeros(yaw.shape, bool)
        m, ok = geodesic.measure(state.geo_field, pos, yaw, geodesic.grid_of(self.config))
        return m, ok & jnp.all(state.geo_goal == state.goal, axis=-1)

    def reset(self, key: jax.Array) -> tuple[EnvState, Observation]:
        k1, k2 = jax.random.split(key)
        return self.reset_to(k2, self.sample_scene(k1))

    # -- step ----------------------------------------------------------------------------------
    # Every entry point (``step``, ``step_command``, ``batch_step``, ``batch_step_command``) runs
    # the one per-environment step ``_step``; the batched ones are ``jax.vmap`` of it, with the
    # costly rare branches (re-spawn draws, scene re-draw) hoisted out of the vmap by
    # ``lstp_jax.batching``. They differ only in how the keys are split.
    def step(self, key: jax.Array, state: EnvState, action: jax.Array):
        """One control step from a policy-space action (A, 2); auto-resets at ``max_steps``.

        An agent whose action has a non-finite entry gets a zero command (it brakes) and
        ``info["invalid_action"]`` says so; every other agent's step is unchanged.
        """
        return self._step(*jax.random.split(key), state, *self._command(action))

    def step_command(self, key: jax.Array, state: EnvState, cmd: jax.Array):
        """One control step from physical commands (A, 2) = (v, w); auto-resets at ``max_steps``.
        A non-finite command is a zero command (``info["invalid_action"]``)."""
        return self._step(*jax.random.split(key), state, *_zero_invalid(cmd, cmd))

    def _command(self, action: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(physical command, invalid agents) of a policy-space action (..., A, 2)."""
        rb = self.config.robot
        return _zero_invalid(dynamics.command_from_action(action, rb.v_max, rb.w_max), action)

    def _step(self, k_step: jax.Array, k_reset: jax.Array, state: EnvState, cmd: jax.Array, bad: jax.Array):
        """The step of one environment: ``step_core`` with ``k_step``, then (training) the scene
        re-draw with ``k_reset`` where the episode is truncated (computed only when needed, also
        under ``jax.vmap``; see ``lstp_jax.batching``)."""
        state, obs, rew, done, info = self.step_core(k_step, state, cmd)
        info["invalid_action"] = bad
        if self.config.episode.mode == "train":
            # on the clock, not info["truncated"], which is False for robots that stand still
            state, obs = lazy_where(state.t >= self.config.episode.max_steps, self.reset, (state, obs), k_reset)
        return self._refresh_fields(state), obs, rew, done, info

    def debug_step(self, key: jax.Array, state: EnvState, action: jax.Array):
        """``step`` under ``jax.experimental.checkify``: returns ``(error, (state, obs, reward,
        done, info))``; ``error.throw()`` raises naming the first non-finite input or output field
        (e.g. ``state.pos``). Jit it like ``step``: ``jax.jit(env.debug_step)``."""
        from jax.experimental import checkify

        def checked(key, state, action):
            _check_finite(checkify, "state", state)
            _check_finite(checkify, "action", action)
            out = self.step(key, state, action)
            _check_finite(checkify, "next", {"state": out[0], "obs": out[1], "reward": out[2]})
            return out

        return checkify.checkify(checked)(key, state, action)

    def step_core(self, key: jax.Array, state: EnvState, cmd: jax.Array):
        """The step without the scene re-draw at truncation; ``info["final_obs"]`` is its obs."""
        mid = self._move(key, state, cmd)
        if self.config.episode.mode == "train":
            # none at all on steps where no agent needs a draw; vectorised draws unless two agents
            # of one environment need one (then sequential, which gives the same result where at
            # most one does). Both ``cond_any`` pairs agree where their predicate is False
            # (``_respawn`` changes only the agents that need a draw), as ``cond_any`` requires.
            def draws(m: Moved, scene: Scene) -> Moved:
                return cond_any(jnp.sum(m.respawned | m.new_goal) >= 2,
                                lambda m, sc: self._respawn(m, sc, sequential=True),
                                lambda m, sc: self._respawn(m, sc, sequential=False), m, scene)
            mid = cond_any(jnp.any(mid.respawned | mid.new_goal), draws, lambda m, sc: m, mid, state.scene)
        return self._finish(state, mid)

    def _move(self, key: jax.Array, state: EnvState, cmd: jax.Array) -> Moved:
        """Steps 1-4 of ``step_core`` up to (not including) the re-spawn / new-goal draws."""
        cfg = self.config
        rb, dyn, rw = cfg.robot, cfg.dynamics, cfg.reward
        obs_geo = state.scene.obstacles
        train = cfg.episode.mode == "train"
        k_drive, k_scan, k_spawn = rng.split(key, 3)
        active = state.active
        cmd = jnp.where(active[:, None], cmd, 0.0)

        # 1. actuators and slip
        wheels, vel, lateral = dynamics.drive(k_drive, state.wheels, cmd, rb, dyn)
        wheels = jnp.where(active[:, None], wheels, 0.0)
        vel = jnp.where(active[:, None], vel, 0.0)
        lateral = jnp.where(active, lateral, 0.0)

        # 2. motion, cut at contact (bisection on the fraction of the step)
        gap = lambda p: disk_gap(p, state.pos, obs_geo, rb.radius)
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
                                  (jnp.zeros_like(state.yaw), jnp.ones_like(state.yaw)), unroll=True)
        frac = jnp.where(blocked, lo, 1.0)
        frac = jnp.where(active, frac, 0.0)
        pos, yaw = pose_at(frac)
        vel_drive = vel  # this step's velocity before the cut at contact (the impact velocity)
        vel = jnp.where(blocked[:, None], vel * frac[:, None], vel)

        # 3. events
        c_obs, c_rob = clearance(pos, obs_geo, rb.radius)
        clr = jnp.minimum(c_obs, c_rob)
        collided = active & (clr < rw.collision_distance)
        dist = jnp.linalg.norm(state.goal - pos, axis=-1)
        heading = sensor.goal_features(pos, yaw, state.goal, cfg.lidar.goal_clip)[..., 1]
        measure = reward_mod.goal_measure(dist, heading, rw)  # at the pose reached, before replay
        geo_measure, geo_ok = self._geo_measure(state, pos, yaw)
        arrived = active & (dist < rw.arrival_radius) & ~collided
        t = state.t + 1
        truncated = jnp.broadcast_to(t >= cfg.episode.max_steps, arrived.shape)
        terminated = arrived | collided
        # what the collision hit (outputs only: nothing below depends on them)
        hit = Hit.where(collided, contact_info(pos, yaw, world_velocity(vel_drive, lateral, yaw), obs_geo, rb.radius))

        # 4. local replay (training); the re-spawn / new-goal draws are ``_respawn``'s
        collisions = state.collisions + collided.astype(jnp.int32)
        restored = jnp.zeros_like(collided)
        respawned = jnp.zeros_like(collided)
        new_goal = jnp.zeros_like(collided)
        back_frames = state.frames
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
            wheels = jnp.where(respawned[:, None], 0.0, wheels)
            vel = jnp.where(respawned[:, None], 0.0, vel)
            collisions = jnp.where(respawned, 0, collisions)
            back_frames = back.frames
        return Moved(pos=pos, yaw=yaw, wheels=wheels, vel=vel, goal=state.goal, collisions=collisions,
                     restored=restored, respawned=respawned, new_goal=new_goal, back_frames=back_frames,
                     arrived=arrived, collided=collided, truncated=truncated, terminated=terminated,
                     clr=clr, measure=measure, geo_measure=geo_measure, geo_ok=geo_ok, t=t, cmd=cmd, k_scan=k_scan,
                     k_spawn=k_spawn, hit=hit)

    def _finish(self, state: EnvState, mid: Moved):
        """Steps 5-6 of ``step_core``: sense at the final poses, reward, replay-buffer write."""
        cfg = self.config
        rb, rw = cfg.robot, cfg.reward
        train = cfg.episode.mode == "train"
        active = state.active
        pos, yaw, goal = mid.pos, mid.yaw, mid.goal
        restored, respawned = mid.restored, mid.respawned
        arrived, collided, terminated = mid.arrived, mid.collided, mid.terminated
        truncated, t = mid.truncated, mid.t
        active_next = active if train else active & ~terminated & ~truncated

        # 5. sense at the final poses
        z = sensor.scan(mid.k_scan, pos, yaw, state.scene.obstacles, cfg.lidar, rb.radius)
        frames = sensor.push_frame(state.frames, z)
        frames = jnp.where(respawned[:, None, None], sensor.fill_frames(z, cfg.lidar.history), frames)
        if train:  # (an agent active at a scene's start stays active in training)
            frames = jnp.where(restored[:, None, None], mid.back_frames, frames)
        else:
            frames = jnp.where(active[:, None, None], frames, state.frames)

        # 6. reward (scan-based terms only for agents whose pose was not reset)
        heading_prev = sensor.goal_features(state.pos, state.yaw, state.goal, cfg.lidar.goal_clip)[..., 1]
        measure_prev = reward_mod.goal_measure(state.dist, heading_prev, rw)
        measure_now = mid.measure
        if self.geodesic_on:  # both ends of the step on the geodesic measure where both have a value
            geo_prev, ok_prev = self._geo_measure(state, state.pos, state.yaw)
            both = ok_prev & mid.geo_ok
            measure_prev = jnp.where(both, geo_prev, measure_prev)
            measure_now = jnp.where(both, mid.geo_measure, measure_now)
        r = reward_mod.reward(measure_prev, measure_now, z, mid.cmd[:, 1], arrived, collided, cfg.lidar, rw)
        if rw.pass_coef > 0 or rw.ttc_coef > 0:  # the robot-robot terms read the world-frame velocities
            v_world = world_velocity(mid.vel, jnp.zeros_like(yaw), yaw)
        if rw.pass_coef > 0:  # the optional right-hand passing norm (not on the arrival / collision steps)
            norm = reward_mod.passing_penalty(pos, yaw, v_world, rw)
            r = r + jnp.where(arrived | collided, 0.0, norm)
        if rw.corridor_coef > 0:  # the optional swept-corridor price (not on the arrival / collision steps)
            swept = reward_mod.corridor_penalty(z, mid.vel[:, 0], cfg.lidar, rw, rb.radius)
            r = r + jnp.where(arrived | collided, 0.0, swept)
        if rw.ttc_coef > 0:  # the optional robot time-to-collision price (not on the arrival / collision steps)
            ttc = reward_mod.ttc_penalty(pos, v_world, rw, rb.radius)
            r = r + jnp.where(arrived | collided, 0.0, ttc)
        r = jnp.where(active, r, 0.0)
        dist_next = jnp.linalg.norm(goal - pos, axis=-1)

        buffer = state.buffer
        if train:
            snap = Snapshot(pos=pos, yaw=yaw, wheels=mid.wheels, vel=mid.vel, frames=frames)
            buffer = write(buffer, t, snap, restored | respawned)

        ep_steps = state.ep_steps + active.astype(jnp.int32)
        info = {
            "arrived": arrived, "collided": collided, "truncated": truncated & active,
            "terminated": terminated, "clearance": mid.clr, "restored": restored, "respawned": respawned,
            "active": active_next, "ep_steps": ep_steps, "cmd": mid.cmd, **mid.hit.as_info(),
        }
        ep_steps = jnp.where(terminated, 0, ep_steps) if train else ep_steps
        # the stall clock: restarts at a restore, a re-spawn, a new goal and whenever the goal distance
        # falls lidar.stall_progress below its value at the last restart; runs while the agent is active
        restart = restored | respawned | mid.new_goal | (dist_next < state.best_dist - cfg.lidar.stall_progress)
        best_dist = jnp.where(restart, dist_next, state.best_dist)
        stall = jnp.where(restart, 0, state.stall + active.astype(jnp.int32))
        new_state = EnvState(scene=state.scene, pos=pos, yaw=yaw, wheels=mid.wheels, vel=mid.vel,
                             frames=frames, goal=goal, dist=dist_next, t=t, active=active_next,
                             collisions=mid.collisions, buffer=buffer, ep_steps=ep_steps,
                             best_dist=best_dist, stall=stall, geo_field=state.geo_field, geo_goal=state.geo_goal,
                             geo_wait=state.geo_wait)
        obs = _observe(new_state, cfg.lidar, rb.dt)
        done = terminated | truncated
        info["final_obs"] = obs
        return new_state, obs, r, done, info

    def _respawn(self, mid: Moved, scene: Scene, sequential: bool) -> Moved:
        """Re-draw starts for ``mid.respawned`` and goals for them and for ``mid.new_goal``.

        Each draw is a uniformly random pool point that keeps ``start_separation`` to the other
        agents' positions (starts) or goals (goals) and ``min_goal_distance`` from the agent's
        own start. ``sequential=True`` draws agent by agent (a ``lax.scan``), so each draw sees
        the ones before it; ``sequential=False`` draws all agents at once, which gives exactly
        the same result whenever at most one agent needs a draw (both use the same random
        numbers) and is ~10x cheaper. ``step_core`` picks the vectorised form unless two or more
        agents of one environment need a draw in one step.
        """
        w = self.config.world
        pool, pool_valid = scene.pool, scene.pool_valid
        px, py = pool[:, 0], pool[:, 1]
        sep2, far2 = w.start_separation ** 2, w.min_goal_distance ** 2
        pos, yaw, goal = mid.pos, mid.yaw, mid.goal
        respawn, need_goal = mid.respawned, mid.respawned | mid.new_goal
        a, p = pos.shape[0], pool.shape[0]
        k = mid.k_spawn
        prio_s = rng.uniform(k, 1, (a, p))
        prio_g = rng.uniform(k, 2, (a, p))
        yaw_draw = rng.uniform(k, 3, (a,), minval=-jnp.pi, maxval=jnp.pi)

        def d2(xy):  # (P, A) squared distances from every pool point to the points xy (A, 2)
            return (px[:, None] - xy[None, :, 0]) ** 2 + (py[:, None] - xy[None, :, 1]) ** 2

        def pick(prio, avail):  # (..., P) -> index of the available point of highest priority
            idx = jnp.argmax(jnp.where(avail, prio, -1.0), axis=-1)
            return idx

        if sequential:
            def body(carry, i):
                pos, yaw, goal = carry
                others = jnp.arange(a) != i
                avail = pool_valid & jnp.all(jnp.where(others[None], d2(pos) >= sep2, True), -1)
                new_p = jnp.where(respawn[i], pool[pick(prio_s[i], avail)], pos[i])
                new_y = jnp.where(respawn[i], yaw_draw[i], yaw[i])
                own = (px - new_p[0]) ** 2 + (py - new_p[1]) ** 2 >= far2
                avail_g = pool_valid & own & jnp.all(jnp.where(others[None], d2(goal) >= sep2, True), -1)
                new_g = jnp.where(need_goal[i], pool[pick(prio_g[i], avail_g)], goal[i])
                return (pos.at[i].set(new_p), yaw.at[i].set(new_y), goal.at[i].set(new_g)), None

            (pos, yaw, goal), _ = jax.lax.scan(body, (pos, yaw, goal), jnp.arange(a))
        else:
            others = ~jnp.eye(a, dtype=bool)  # (A agent, A other)
            sep_ok = d2(pos) >= sep2  # (P, A other)
            avail = pool_valid[None] & jnp.all(jnp.where(others[:, None, :], sep_ok[None], True), -1)  # (A, P)
            new_p = jnp.where(respawn[:, None], pool[pick(prio_s, avail)], pos)
            own = (px[None] - new_p[:, :1]) ** 2 + (py[None] - new_p[:, 1:]) ** 2 >= far2  # (A, P)
            sep_g = d2(goal) >= sep2
            avail_g = pool_valid[None] & own & jnp.all(jnp.where(others[:, None, :], sep_g[None], True), -1)
            goal = jnp.where(need_goal[:, None], pool[pick(prio_g, avail_g)], goal)
            yaw = jnp.where(respawn, yaw_draw, yaw)
            pos = new_p
        return mid.replace(pos=pos, yaw=yaw, goal=goal)

    # -- many environments -------------------------------------------------------------------
    def batch_reset(self, key: jax.Array, num_envs: int) -> tuple[EnvState, Observation]:
        return jax.vmap(self.reset)(jax.random.split(key, num_envs))

    def batch_step(self, key: jax.Array, state: EnvState, action: jax.Array):
        """``step`` over a batch of environments (action (E, A, 2)); the re-spawn draws and the
        scene re-draw of truncated environments are only computed on steps where one needs it."""
        return self._batch_step(key, state, *self._command(action))

    def batch_step_command(self, key: jax.Array, state: EnvState, cmd: jax.Array):
        """``step_command`` over a batch of environments (cmd (E, A, 2))."""
        return self._batch_step(key, state, *_zero_invalid(cmd, cmd))

    def _batch_step(self, key: jax.Array, state: EnvState, cmd: jax.Array, bad: jax.Array):
        """``jax.vmap(_step)`` with environment e's keys the e-th of ``split(k_step, E)`` and
        ``split(k_reset, E)``, ``k_step, k_reset = split(key)``."""
        num_envs = cmd.shape[0]
        k_step, k_reset = jax.random.split(key)
        return jax.vmap(self._step)(jax.random.split(k_step, num_envs), jax.random.split(k_reset, num_envs),
                                    state, cmd, bad)
