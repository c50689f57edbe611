"""A planner expert: the grid planner of ``lstp_jax.feasibility`` turned into a controller.

For one scene and each agent's goal, ``plan_fields`` computes on the host (numpy / scipy) a
cost-to-goal field on the configuration-space grid of ``feasibility`` (the plane minus the
footprints grown by ``robot.radius + reward.collision_distance``; ``grid_axes``, ``free_mask`` and
the 8-neighbour graph are the planner's own): Dijkstra from the goal cell, with every edge priced
by its length times a clearance cost ``1 + clearance_weight * max(0, 1 - c / clearance_margin)^2``
(``c`` the distance of the cell to the grown obstacles), so the expert's paths keep off the
obstacles where the free space allows and still squeeze through a narrow passage where it must.
Cells inside the grown obstacles get the cost of their nearest free cell plus ``blocked_penalty``
plus their distance to it (the field slopes out of the obstacles), cells of a free region cut off
from the goal the largest finite cost plus ``blocked_penalty`` (an infeasible trial: the expert
stops there, as the planner says it must).

``expert_command`` is pure JAX (jit / vmap): at the robot pose it follows the steepest descent of
the bilinearly interpolated field for ``lookahead`` metres (``lookahead_steps`` steps, each to the
lowest of ``directions`` points around, see ``carrot``) to a carrot point, and steers at it::

    e = wrap(angle(carrot - p) - yaw)
    w = clip(k_heading * e, -w_max, w_max)
    v = v_max * max(0, cos e)^heading_power * clip((clearance - stop_clearance) / slow_clearance, v_floor, 1)
        * min(1, goal_gain * distance to the goal)

and (v, w) = (0, 0) within ``arrival_radius`` of the goal. Near the goal (closer than the look-ahead)
the carrot is the goal itself. The clearance is the exact one (footprint SDF minus the robot radius),
so the expert is privileged: it sees the obstacle geometry, never the LiDAR.

Other robots are not in the field. With ``robots="ignore"`` (the default) the expert is meant for
single-robot scenes (``single-5``, ``single-15``, ``single-30``), where it reaches the goal of a
solvable trial (``python -m lstp_jax.expert`` measures how often; tests/test_imitation.py checks it
on a few scenes). With ``robots="orca"`` (``social_command``), in scenes with several robots, the
carrot's direction at the same speed is NH-ORCA's preferred velocity, and NH-ORCA keeps the robots
apart and passes them on the right (``python -m lstp_jax.expert --preset multi-10 --expert.robots orca``).

``python -m lstp_jax.expert --preset single-30 --episodes 20`` drives the expert through ``NavEnv``
in evaluation mode on random scenes of a preset and prints its success rate on the trials the
planner calls feasible.
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from .cli import parse
from .config import Config, RobotConfig
from .feasibility import _graph, cell_of, free_mask, grid_axes, grown_radius
from .geometry import clearance
from .orca import OrcaConfig, orca_holonomic_velocity
from .types import Obstacles, Scene


@dataclass(frozen=True)
class ExpertConfig:
    """Planner grid and controller gains of the expert (every field is a flag of the commands
    that use it, under ``--expert.``)."""

    res: float = 0.05
    """grid cell of the cost field, m, in (0, 0.2]"""
    clearance_margin: float = 0.35
    """m: cells nearer than this to the grown obstacles cost more (0: shortest paths)"""
    clearance_weight: float = 4.0
    """extra cost factor of a cell touching the grown obstacles (falls quadratically to 0 at the margin)"""
    blocked_penalty: float = 5.0
    """m of cost added inside the grown obstacles and in regions cut off from the goal"""
    lookahead: float = 0.4
    """m: the carrot is this far down the field's steepest descent"""
    lookahead_steps: int = 8
    """descent steps to the carrot"""
    directions: int = 24
    """directions compared at each descent step"""
    k_heading: float = 3.0
    """w = k_heading * heading error (rad/s per rad), clipped to +-w_max"""
    heading_power: float = 2.0
    """v falls as cos(heading error)^heading_power (0 beyond 90 degrees)"""
    slow_clearance: float = 0.3
    """m: v ramps down when the clearance is below stop_clearance + this"""
    stop_clearance: float = 0.02
    """m: clearance at which v reaches v_floor of its value"""
    v_floor: float = 0.25
    """fraction of the speed kept at the smallest clearance (so the robot never stalls on the margin)"""
    goal_gain: float = 2.0
    """v <= v_max * goal_gain * distance to the goal (1/m): slows down on the last half metre"""
    robots: str = "ignore"
    """the other robots: ``ignore`` (the single-robot expert: they are not in the field); ``orca``: the
    speed and heading towards the carrot are the preferred velocity of NH-ORCA (``lstp_jax.orca``),
    which keeps the robots apart and, with its right-hand bias, passes them on the right"""
    right_hand_bias: float = OrcaConfig.right_hand_bias
    """rad: with ``robots=orca``, the preferred velocity is turned clockwise by this while another
    active robot is within ``right_hand_dist`` (``OrcaConfig.right_hand_bias``)"""
    right_hand_dist: float = OrcaConfig.right_hand_dist
    """m: "within" for ``right_hand_bias`` (centre distance; ``OrcaConfig.right_hand_dist``)"""

    def validate(self) -> "ExpertConfig":
        def need(ok, name, v, allowed):
            if not ok:
                raise ValueError(f"--expert.{name.replace('_', '-')} = {v!r} is invalid; allowed: {allowed}")
        need(math.isfinite(self.res) and 0 < self.res <= 0.2, "res", self.res, "(0, 0.2] m")
        need(math.isfinite(self.clearance_margin) and self.clearance_margin >= 0, "clearance_margin",
             self.clearance_margin, ">= 0 m")
        need(math.isfinite(self.clearance_weight) and self.clearance_weight >= 0, "clearance_weight",
             self.clearance_weight, ">= 0")
        need(math.isfinite(self.blocked_penalty) and self.blocked_penalty > 0, "blocked_penalty",
             self.blocked_penalty, "> 0 m")
        need(math.isfinite(self.lookahead) and self.lookahead > 0, "lookahead", self.lookahead, "> 0 m")
        need(self.lookahead_steps >= 1, "lookahead_steps", self.lookahead_steps, ">= 1")
        need(self.directions >= 4, "directions", self.directions, ">= 4")
        need(math.isfinite(self.k_heading) and self.k_heading > 0, "k_heading", self.k_heading, "> 0")
        need(math.isfinite(self.heading_power) and self.heading_power >= 0, "heading_power",
             self.heading_power, ">= 0")
        need(math.isfinite(self.slow_clearance) and self.slow_clearance > 0, "slow_clearance",
             self.slow_clearance, "> 0 m")
        need(math.isfinite(self.stop_clearance) and self.stop_clearance >= 0, "stop_clearance",
             self.stop_clearance, ">= 0 m")
        need(math.isfinite(self.v_floor) and 0 <= self.v_floor <= 1, "v_floor", self.v_floor, "[0, 1]")
        need(math.isfinite(self.goal_gain) and self.goal_gain > 0, "goal_gain", self.goal_gain, "> 0 (1/m)")
        need(self.robots in ("ignore", "orca"), "robots", self.robots, "ignore, orca")
        need(math.isfinite(self.right_hand_bias) and abs(self.right_hand_bias) < math.pi / 2, "right_hand_bias",
             self.right_hand_bias, "(-pi/2, pi/2) rad")
        need(math.isfinite(self.right_hand_dist) and self.right_hand_dist > 0, "right_hand_dist",
             self.right_hand_dist, "> 0 m")
        return self


@struct.dataclass
class ExpertField:
    """Cost-to-goal fields of one scene's agents (batch them with a leading axis)."""

    cost: jax.Array  # (A, ny, nx) float32, m of (clearance-weighted) path to the agent's goal
    origin: jax.Array  # (2,) float32 centre of cell (0, 0): (xs[0], ys[0])
    res: jax.Array  # () float32 cell size, m
    feasible: jax.Array  # (A,) bool: the agent's start and goal are in one free region


# -- host: the fields ------------------------------------------------------------------------

def _weighted_graph(free: np.ndarray, res: float, ecfg: ExpertConfig):
    """The planner's 8-neighbour graph with each edge's length times the mean clearance cost of its
    two cells; also the clearance (m) of every free cell to the grown obstacles."""
    from scipy.ndimage import distance_transform_edt
    g = _graph(free, res).tocoo()
    clr = distance_transform_edt(free) * res  # a free cell's distance to the nearest blocked cell centre
    if ecfg.clearance_margin > 0 and ecfg.clearance_weight > 0:
        c = 1.0 + ecfg.clearance_weight * np.clip(1.0 - clr / ecfg.clearance_margin, 0.0, None) ** 2
    else:
        c = np.ones_like(clr)
    c = c.ravel()
    data = g.data * 0.5 * (c[g.row] + c[g.col])
    from scipy.sparse import coo_matrix
    return coo_matrix((data, (g.row, g.col)), shape=g.shape).tocsr(), clr


def _fill(dist: np.ndarray, free: np.ndarray, res: float, penalty: float) -> np.ndarray:
    """Finite everywhere: blocked cells get their nearest free cell's cost + penalty + the distance
    to it; free cells the goal cannot be reached from get the largest finite cost + penalty."""
    from scipy.ndimage import distance_transform_edt
    reach = np.isfinite(dist)
    top = float(dist[reach].max()) if reach.any() else 0.0
    out = np.where(reach, dist, top + penalty)
    out = np.where(free, out, 0.0)
    d, (ri, ci) = distance_transform_edt(~free, return_indices=True)
    blocked = ~free
    out[blocked] = out[ri[blocked], ci[blocked]] + penalty + d[blocked] * res
    return out.astype(np.float32)


def plan_field(obs: Obstacles, starts: np.ndarray, goals: np.ndarray, config: Config,
               ecfg: ExpertConfig = ExpertConfig()) -> ExpertField:
    """The expert's cost fields of one scene (host; ``obs`` of one scene, ``goals`` (A, 2))."""
    from scipy.sparse.csgraph import dijkstra
    ecfg.validate()
    xs, ys = grid_axes(config, ecfg.res)
    free = free_mask(obs, xs, ys, grown_radius(config))
    g, _ = _weighted_graph(free, ecfg.res, ecfg)
    nx = len(xs)
    costs, feasible = [], []
    for s, t in zip(np.asarray(starts), np.asarray(goals)):
        (rt, ct), (rs, cs) = cell_of(t, xs, ys), cell_of(s, xs, ys)
        if free[rt, ct]:
            dist = dijkstra(g, indices=rt * nx + ct, min_only=True).reshape(free.shape)
        else:  # a goal inside the grown obstacles (never for valid scenes): nothing reaches it
            dist = np.full(free.shape, np.inf)
        feasible.append(bool(free[rs, cs] and np.isfinite(dist[rs, cs])))
        costs.append(_fill(dist, free, ecfg.res, ecfg.blocked_penalty))
    return ExpertField(cost=jnp.asarray(np.stack(costs)), origin=jnp.asarray([xs[0], ys[0]], jnp.float32),
                       res=jnp.float32(ecfg.res), feasible=jnp.asarray(feasible))


def plan_fields(scenes: Scene, config: Config, ecfg: ExpertConfig = ExpertConfig(), bar=None) -> ExpertField:
    """``plan_field`` of every scene of a batch (leading axis E): fields (E, A, ny, nx)."""
    scenes = jax.device_get(scenes)
    n = int(np.shape(scenes.goal)[0])
    out = []
    for e in range(n):
        obs = jax.tree.map(lambda x: x[e], scenes.obstacles)
        out.append(plan_field(obs, scenes.start_pos[e], scenes.goal[e], config, ecfg))
        if bar is not None:
            bar.update(1)
    return jax.tree.map(lambda *x: jnp.stack(x), *out)


# -- jit: the controller -----------------------------------------------------------------------

def field_value(cost: jax.Array, origin: jax.Array, res: jax.Array, p: jax.Array) -> jax.Array:
    """Bilinear interpolation of one field (ny, nx) at points p (..., 2) (clamped at the border)."""
    ny, nx = cost.shape
    u = jnp.clip((p[..., 0] - origin[0]) / res, 0.0, nx - 1.000001)
    v = jnp.clip((p[..., 1] - origin[1]) / res, 0.0, ny - 1.000001)
    i, j = jnp.floor(v).astype(jnp.int32), jnp.floor(u).astype(jnp.int32)
    fv, fu = v - i, u - j
    c00, c01 = cost[i, j], cost[i, j + 1]
    c10, c11 = cost[i + 1, j], cost[i + 1, j + 1]
    return (1 - fv) * ((1 - fu) * c00 + fu * c01) + fv * ((1 - fu) * c10 + fu * c11)


def carrot(cost: jax.Array, origin: jax.Array, res: jax.Array, p: jax.Array, goal: jax.Array,
           ecfg: ExpertConfig) -> jax.Array:
    """The point ``lookahead`` m down the steepest descent of one field from p (2,); the goal
    itself when it is nearer than that.

    Each of the ``lookahead_steps`` steps moves to the lowest of ``directions`` points on a circle
    of radius lookahead / lookahead_steps around the current point (and stays where none is lower):
    a descent by comparing values, which follows a narrow passage where the field's gradient,
    dominated by the steep walls of the grown obstacles on both sides, would zig-zag across it."""
    step = ecfg.lookahead / ecfg.lookahead_steps
    th = jnp.arange(ecfg.directions) * (2 * jnp.pi / ecfg.directions)
    ring = step * jnp.stack([jnp.cos(th), jnp.sin(th)], -1)  # (K, 2)

    def body(_, q):
        cand = q + ring
        f = field_value(cost, origin, res, cand)
        k = jnp.argmin(f)
        return jnp.where(f[k] < field_value(cost, origin, res, q), cand[k], q)

    q = jax.lax.fori_loop(0, ecfg.lookahead_steps, body, p)
    near = jnp.linalg.norm(goal - p) <= ecfg.lookahead
    return jnp.where(near, goal, q)


def _carrot_slow_dist(field: ExpertField, pos: jax.Array, goal: jax.Array, obs: Obstacles, robot: RobotConfig,
                      ecfg: ExpertConfig) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Per agent of one scene: the carrot (A, 2), the clearance slow-down factor in [v_floor, 1]
    (A,) and the distance to the goal (A,)."""
    target = jax.vmap(lambda c, p, g: carrot(c, field.origin, field.res, p, g, ecfg))(field.cost, pos, goal)
    c_obs, _ = clearance(pos, obs, robot.radius)
    slow = jnp.clip((c_obs - ecfg.stop_clearance) / ecfg.slow_clearance, ecfg.v_floor, 1.0)
    return target, slow, jnp.linalg.norm(goal - pos, axis=-1)


def expert_command(field: ExpertField, pos: jax.Array, yaw: jax.Array, goal: jax.Array, obs: Obstacles,
                   robot: RobotConfig, arrival_radius: float, ecfg: ExpertConfig = ExpertConfig()) -> jax.Array:
    """The expert's physical commands (A, 2) = (v, w) of one scene's agents (jit / vmap over scenes)."""
    target, slow, dist = _carrot_slow_dist(field, pos, goal, obs, robot, ecfg)
    d = target - pos
    err = jnp.arctan2(d[:, 1], d[:, 0]) - yaw
    err = jnp.arctan2(jnp.sin(err), jnp.cos(err))
    w = jnp.clip(ecfg.k_heading * err, -robot.w_max, robot.w_max)
    v = robot.v_max * jnp.maximum(jnp.cos(err), 0.0) ** ecfg.heading_power * slow
    v = jnp.minimum(v, robot.v_max * ecfg.goal_gain * dist)
    at_goal = dist < arrival_radius
    return jnp.where(at_goal[:, None], 0.0, jnp.stack([v, w], -1))


def social_command(field: ExpertField, pos: jax.Array, yaw: jax.Array, vel: jax.Array, goal: jax.Array,
                   active: jax.Array, obs: Obstacles, robot: RobotConfig, arrival_radius: float,
                   ecfg: ExpertConfig = ExpertConfig()) -> jax.Array:
    """The expert among other robots (``robots=orca``), commands (A, 2) of one scene's agents: the
    carrot's direction at ``expert_command``'s speed (clearance slow-down, goal gain) is NH-ORCA's
    preferred velocity; NH-ORCA (the agents, the obstacles, the kinematic limits and its right-hand
    bias) turns it into a collision-free velocity, which the expert's own steering law follows
    (``w = k_heading * e``, ``v = |v_orca| cos(e)^heading_power``, within NH-ORCA's forward cap), so
    that its commands among robots and alone are of one kind. ``vel`` (A, 2) is the measured [v, w]
    of ``NavEnv``'s state."""
    target, slow, dist = _carrot_slow_dist(field, pos, goal, obs, robot, ecfg)
    d = target - pos
    n = jnp.linalg.norm(d, axis=-1, keepdims=True)
    heading = jnp.stack([jnp.cos(yaw), jnp.sin(yaw)], -1)
    dirn = jnp.where(n > 1e-9, d / jnp.where(n > 1e-9, n, 1.0), heading)
    speed = robot.v_max * slow * jnp.minimum(1.0, ecfg.goal_gain * dist)
    ocfg = OrcaConfig(time_step=robot.dt, right_hand_bias=ecfg.right_hand_bias, right_hand_dist=ecfg.right_hand_dist)
    vxy = vel[:, :1] * heading
    v_h, _, cap = orca_holonomic_velocity(pos, yaw, vxy, goal, active, obs, robot.radius, robot.v_max, robot.w_max,
                                          ocfg, pref=dirn * speed[:, None])
    sp = jnp.linalg.norm(v_h, axis=-1)
    ang = jnp.where(sp > 1e-4, jnp.arctan2(v_h[:, 1], v_h[:, 0]), jnp.arctan2(dirn[:, 1], dirn[:, 0]))
    err = jnp.arctan2(jnp.sin(ang - yaw), jnp.cos(ang - yaw))
    w = jnp.clip(ecfg.k_heading * err, -robot.w_max, robot.w_max)
    v = sp * jnp.maximum(jnp.cos(err), 0.0) ** ecfg.heading_power
    cmd = jnp.stack([v, w], -1)
    # the cap applied to the stacked command: v = minimum(v, cap) before the stack makes XLA:CPU
    # (jax 0.10.2) fail inside a scan ("Failed to translate module to LLVM IR")
    cmd = cmd.at[:, 0].set(jnp.minimum(cmd[:, 0], cap))
    cmd = jnp.where(jnp.asarray(active, bool)[:, None], cmd, 0.0)
    return jnp.where((dist < arrival_radius)[:, None], 0.0, cmd)


def make_expert(config: Config, ecfg: ExpertConfig = ExpertConfig()):
    """``act(fields (E, ...), state) -> cmd (E, A, 2)``: the expert over a batch of ``NavEnv`` states
    (``social_command`` where ``ecfg.robots`` is ``orca`` and a scene has several robots)."""
    ecfg.validate()
    rb, ar = config.robot, config.reward.arrival_radius
    social = ecfg.robots == "orca" and config.world.num_agents > 1

    def one(f, s):
        if social:
            return social_command(f, s.pos, s.yaw, s.vel, s.goal, s.active, s.scene.obstacles, rb, ar, ecfg)
        return expert_command(f, s.pos, s.yaw, s.goal, s.scene.obstacles, rb, ar, ecfg)

    def act(fields: ExpertField, state) -> jax.Array:
        return jax.vmap(one)(fields, state)

    return act


# -- driving the expert through NavEnv ---------------------------------------------------------

def run_expert(config: Config, scenes: Scene, fields: ExpertField, key: jax.Array, max_steps: int,
               ecfg: ExpertConfig = ExpertConfig(), chunk: int = 50) -> dict:
    """Drive the expert through ``NavEnv`` (evaluation mode: an agent that arrives or collides
    stops) from the starts of ``scenes`` (E, ...) for at most ``max_steps`` steps. Returns numpy
    ``arrived``, ``collided`` (E, A) bool and ``steps`` (E, A) int."""
    from .env import NavEnv
    cfg = config.eval_mode().override(episode={"max_steps": max_steps})
    env = NavEnv(cfg)
    act = make_expert(cfg, ecfg)
    e = int(np.shape(scenes.goal)[0])
    k_reset, k_run = jax.random.split(key)
    state, _ = jax.jit(jax.vmap(env.reset_to))(jax.random.split(k_reset, e), scenes)

    @jax.jit
    def run(state, fields, key, arrived, collided):  # fields as an argument: not baked into the program
        def body(carry, k):
            state, arrived, collided = carry
            cmd = act(fields, state)
            state, _, _, _, info = env.batch_step_command(k, state, cmd)
            return (state, arrived | info["arrived"], collided | info["collided"]), None

        (state, arrived, collided), _ = jax.lax.scan(body, (state, arrived, collided), jax.random.split(key, chunk))
        return state, arrived, collided

    arrived = jnp.zeros(state.active.shape, bool)
    collided = jnp.zeros(state.active.shape, bool)
    for i in range(math.ceil(max_steps / chunk)):
        state, arrived, collided = run(state, fields, jax.random.fold_in(k_run, i), arrived, collided)
        if not bool(jnp.any(state.active)):
            break
    return {"arrived": np.asarray(arrived), "collided": np.asarray(collided), "steps": np.asarray(state.ep_steps)}


_DRAWS: dict = {}
"""``sample_scenes``' compiled batch draw per config (a new ``jax.jit`` on every call would trace it
again: ``lstp_jax.teacher`` calls it every few PPO updates)."""


def sample_scenes(config: Config, key: jax.Array, n: int) -> Scene:
    """``n`` random scenes of ``config`` whose placement succeeded (``scene.ok``), drawn in one batch
    (and re-drawn batches for the few that failed)."""
    from .scenario import sample_scene
    if config not in _DRAWS:
        _DRAWS[config] = jax.jit(jax.vmap(lambda k: sample_scene(k, config)))
    draw = _DRAWS[config]
    got, i = [], 0
    while sum(int(np.sum(np.asarray(s.ok))) for s in got) < n:
        s = jax.device_get(draw(jax.random.split(jax.random.fold_in(key, i), n)))
        got.append(s)
        i += 1
        if i > 20:
            raise RuntimeError(f"{config.name}: scene placement keeps failing")
    allv = jax.tree.map(lambda *x: np.concatenate(x), *got)
    idx = np.flatnonzero(allv.ok)[:n]
    return jax.tree.map(lambda x: jnp.asarray(x[idx]), allv)


def reference_feasible(scenes: Scene, config: Config, res: float = 0.02) -> np.ndarray:
    """(E, A) bool: the trials ``lstp_jax.feasibility.shortest_paths`` finds a path for (its own
    0.02 m grid, finer than the expert's)."""
    from .feasibility import shortest_paths
    scenes = jax.device_get(scenes)
    return np.stack([np.isfinite(shortest_paths(jax.tree.map(lambda x: x[e], scenes.obstacles), scenes.start_pos[e],
                                                scenes.goal[e], config, res)) for e in range(len(scenes.goal))])


def summarize_run(r: dict, feasible: np.ndarray) -> dict:
    """SR / CR / TR (%) of ``run_expert``'s outcome over the feasible trials."""
    f = np.asarray(feasible, bool)
    n = int(f.sum())
    pct = lambda x: 100.0 * float(x[f].mean()) if n else float("nan")
    steps = r["steps"][f & r["arrived"]]
    sr, cr = pct(r["arrived"]), pct(r["collided"])
    return {"feasible": n, "SR": sr, "CR": cr, "TR": 100.0 - sr - cr,
            "steps_median": float(np.median(steps)) if len(steps) else float("nan"),
            "infeasible": int((~f).sum()), "infeasible_arrived": int(r["arrived"][~f].sum())}


def control_config(preset_name: str, control_hz: float = 15.0, max_steps: int = 625, frame_stride: int = 1) -> Config:
    """The environment config of a single-robot stage as the ``lstp-nav`` training recipe sets it up
    (control rate, episode limit, reward calibration, replay length)."""
    from .train import RECIPES, TrainConfig
    import dataclasses
    tc = dataclasses.replace(TrainConfig(), **{**RECIPES["lstp-nav"], "control_hz": control_hz, "max_steps": max_steps,
                                                     "frame_stride": frame_stride})
    return tc.env_config(preset_name)


@dataclass(frozen=True)
class ExpertRunConfig:
    """``python -m lstp_jax.expert``: every field is a flag."""

    preset: str = "single-30"
    """world (a preset of ``lstp_jax.config.PRESETS``; with several robots, e.g. ``orig-multi-10`` or
    ``multi-10``, give ``--expert.robots orca`` for the expert that avoids them)"""
    episodes: int = 20
    """random scenes to drive"""
    seed: int = 0
    control_hz: float = 15.0
    """control rate (the lstp-nav recipe's 15 Hz)"""
    max_steps: int = 625
    """episode limit in steps (625 = 41.7 s at 15 Hz)"""
    expert: ExpertConfig = ExpertConfig()


def main(argv: Sequence[str] | None = None) -> int:
    from .config import PRESETS
    a = parse(ExpertRunConfig, argv, prog="python -m lstp_jax.expert", description=__doc__.split("\n\n")[0])
    err = None
    if a.preset not in PRESETS:
        err = f"--preset {a.preset!r} is invalid; allowed: " + ", ".join(PRESETS)
    elif a.episodes < 1:
        err = f"--episodes {a.episodes} is invalid; allowed: >= 1"
    elif not (math.isfinite(a.control_hz) and a.control_hz > 0):
        err = f"--control-hz {a.control_hz} is invalid; allowed: > 0"
    elif a.max_steps < 1:
        err = f"--max-steps {a.max_steps} is invalid; allowed: >= 1"
    else:
        try:
            a.expert.validate()
        except ValueError as e:
            err = str(e)
    if err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    cfg = control_config(a.preset, a.control_hz, a.max_steps)
    scenes = sample_scenes(cfg, jax.random.PRNGKey(a.seed), a.episodes)
    from tqdm.auto import tqdm
    with tqdm(total=a.episodes, desc="planning", unit="scene") as bar:
        fields = plan_fields(scenes, cfg, a.expert, bar)
    r = run_expert(cfg, scenes, fields, jax.random.PRNGKey(a.seed + 1), a.max_steps, a.expert)
    s = summarize_run(r, reference_feasible(scenes, cfg))
    print(f"{a.preset} at {a.control_hz:g} Hz, {a.episodes} scenes (seed {a.seed}, robots {a.expert.robots}), "
          f"{s['feasible']} feasible agent-trials "
          f"(lstp_jax.feasibility, 0.02 m grid): expert SR {s['SR']:.1f} %, CR {s['CR']:.1f} %, trap {s['TR']:.1f} % "
          f"on the feasible ones; median steps to the goal {s['steps_median']:.0f}; "
          f"{s['infeasible_arrived']}/{s['infeasible']} infeasible ones arrived")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
