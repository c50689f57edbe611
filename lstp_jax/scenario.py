"""Scenes: obstacle footprints as arrays, start/goal sampling inside jit, JSON load/save.

Sampling is fixed-size batched rejection (SPEC §4): ``world.candidates`` points are drawn at
once, those with ``world.start_clearance`` from every footprint form a pool, and starts and goals
are picked greedily from the pool in ``num_agents`` vectorised steps honouring the separations.
``Scene.ok`` reports whether every constraint was met; ``sample_scene_checked`` raises if not.
"""
from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .config import SHAPES, Config, WorldConfig
from .geometry import footprint_sdf
from .types import WALL_SHAPE_ID, Obstacles, Scene


class ScenarioError(ValueError):
    """A scenario file or scene that cannot be used."""


def shape_table(world: WorldConfig) -> tuple[np.ndarray, np.ndarray]:
    """Footprint parameters per shape id: half-extents (4, 2) and sweep radius (4,)."""
    half = np.array([
        [0.0, 0.0],  # sphere
        [world.cube_size / 2, world.cube_size / 2],  # cube
        [world.capsule_length / 2, 0.0],  # capsule lying flat: a segment swept by a disk
        [0.0, 0.0],  # upright cylinder
    ], np.float32)
    radius = np.array([world.sphere_radius, 0.0, world.capsule_radius, world.cylinder_radius], np.float32)
    return half, radius


def wall_obstacles(world: WorldConfig) -> Obstacles:
    """Four boundary walls just outside the arena."""
    w, h = world.arena
    t = world.wall_thickness
    pos = np.array([[0, h / 2 + t / 2], [0, -h / 2 - t / 2], [w / 2 + t / 2, 0], [-w / 2 - t / 2, 0]], np.float32)
    half = np.array([[w / 2 + t, t / 2], [w / 2 + t, t / 2], [t / 2, h / 2 + t], [t / 2, h / 2 + t]], np.float32)
    return Obstacles(shape=jnp.full((4,), WALL_SHAPE_ID, jnp.int32), pos=jnp.asarray(pos),
                     yaw=jnp.zeros((4,), jnp.float32), half=jnp.asarray(half),
                     radius=jnp.zeros((4,), jnp.float32), valid=jnp.ones((4,), bool))


def concat_obstacles(a: Obstacles, b: Obstacles) -> Obstacles:
    return jax.tree.map(lambda x, y: jnp.concatenate([x, y], 0), a, b)


def sample_obstacles(key: jax.Array, world: WorldConfig) -> Obstacles:
    """``world.num_obstacles`` footprints, shapes uniform over ``world.shapes``, yaw in [0, pi)."""
    m = max(world.num_obstacles, 1)  # keep one (invalid) slot so arrays are never empty
    half_t, rad_t = shape_table(world)
    allowed = jnp.asarray([SHAPES.index(s) for s in world.shapes], jnp.int32)
    k1, k2, k3 = jax.random.split(key, 3)
    shape = allowed[jax.random.randint(k1, (m,), 0, allowed.shape[0])]
    lo = -jnp.asarray(world.arena, jnp.float32) / 2
    pos = jax.random.uniform(k2, (m, 2), minval=lo, maxval=-lo)
    yaw = jax.random.uniform(k3, (m,), minval=0.0, maxval=math.pi)
    valid = jnp.arange(m) < world.num_obstacles
    obs = Obstacles(shape=shape, pos=pos, yaw=yaw, half=jnp.asarray(half_t)[shape],
                    radius=jnp.asarray(rad_t)[shape], valid=valid)
    if world.walls:
        obs = concat_obstacles(obs, wall_obstacles(world))
    return obs


def sample_pool(key: jax.Array, obs: Obstacles, world: WorldConfig, robot_radius: float):
    """Points with the start clearance from every footprint: (pool (P, 2), valid (P,))."""
    n, p = world.candidates, world.pool_size
    half = jnp.asarray(world.arena, jnp.float32) / 2 - robot_radius
    pts = jax.random.uniform(key, (n, 2), minval=-half, maxval=half)
    ok = jnp.min(footprint_sdf(pts, obs), axis=-1) >= world.start_clearance
    order = jnp.argsort(~ok, stable=True)[:p]  # valid points first, in random order
    return pts[order], ok[order]


def pick(key: jax.Array, avail: jax.Array) -> tuple[jax.Array, jax.Array]:
    """A uniformly random index among ``avail`` (P,) and whether any was available."""
    prio = jax.random.uniform(key, avail.shape)
    idx = jnp.argmax(jnp.where(avail, prio, -1.0))
    return idx, avail[idx]


def pick_starts_goals(key: jax.Array, pool: jax.Array, pool_valid: jax.Array, num_agents: int,
                      world: WorldConfig):
    """Greedy vectorised choice of separated starts, then goals far enough from each start."""
    k_s, k_g = jax.random.split(key)
    sep2 = world.start_separation ** 2
    far2 = world.min_goal_distance ** 2

    def choose_start(avail, k):
        idx, ok = pick(k, avail)
        p = pool[idx]
        avail = avail & (jnp.sum((pool - p) ** 2, -1) >= sep2)
        return avail, (p, ok)

    _, (starts, ok_s) = jax.lax.scan(choose_start, pool_valid, jax.random.split(k_s, num_agents))

    def choose_goal(avail, xs):
        k, s = xs
        a = avail & (jnp.sum((pool - s) ** 2, -1) >= far2)
        idx, ok = pick(k, a)
        g = pool[idx]
        avail = avail & (jnp.sum((pool - g) ** 2, -1) >= sep2)
        return avail, (g, ok)

    _, (goals, ok_g) = jax.lax.scan(choose_goal, pool_valid, (jax.random.split(k_g, num_agents), starts))
    return starts, goals, jnp.all(ok_s) & jnp.all(ok_g)


def circle_starts_goals(obs: Obstacles, world: WorldConfig):
    """Layout ``circle``: agent i starts at angle 2 pi i / N on a circle of ``circle_radius``
    around the origin, facing the centre, its goal the antipodal point. ``ok`` when every start
    and goal has ``start_clearance`` from every footprint."""
    n = world.num_agents
    theta = 2 * math.pi * jnp.arange(n, dtype=jnp.float32) / n
    starts = world.circle_radius * jnp.stack([jnp.cos(theta), jnp.sin(theta)], -1)
    goals = -starts
    yaw = jnp.arctan2(-starts[:, 1], -starts[:, 0])
    ok = jnp.min(footprint_sdf(jnp.concatenate([starts, goals]), obs)) >= world.start_clearance
    return starts, goals, yaw, ok


def _swap_some(key, obs: Obstacles, starts, goals, yaw, ok, w: WorldConfig):
    """Layout "mixed": with probability ``circle_fraction`` replace the random layout's starts and
    goals by a circle swap and clear its points of the obstacles within ``start_clearance`` (walls
    kept). The pool (re-spawns, later goals) is the random layout's either way."""
    c_starts, c_goals, c_yaw, _ = circle_starts_goals(obs, w)
    sdf = footprint_sdf(jnp.concatenate([c_starts, c_goals]), obs)  # (2A, M)
    clash = (jnp.min(sdf, axis=0) < w.start_clearance) & (jnp.arange(obs.valid.shape[0]) < w.num_obstacles)
    swap = jax.random.uniform(key) < w.circle_fraction
    obs = obs.replace(valid=obs.valid & ~(swap & clash))
    pick = lambda a, b: jnp.where(swap, a, b)
    return pick(c_starts, starts), pick(c_goals, goals), pick(c_yaw, yaw), pick(True, ok), obs


def sample_scene(key: jax.Array, config: Config) -> Scene:
    """A random scene of SPEC §4 (jit-able), or with ``world.layout == "circle"`` random
    obstacles around a circle of agents. Check ``scene.ok``."""
    w = config.world
    k_o, k_p, k_a, k_y = jax.random.split(key, 4)
    obs = sample_obstacles(k_o, w)
    pool, pool_valid = sample_pool(k_p, obs, w, config.robot.radius)
    if w.layout == "circle":
        starts, goals, yaw, ok = circle_starts_goals(obs, w)
    else:
        starts, goals, ok = pick_starts_goals(k_a, pool, pool_valid, w.num_agents, w)
        yaw = jax.random.uniform(k_y, (w.num_agents,), minval=-math.pi, maxval=math.pi)
        if w.layout == "mixed":
            starts, goals, yaw, ok, obs = _swap_some(jax.random.fold_in(key, 4), obs, starts, goals, yaw, ok, w)
    return Scene(obstacles=obs, start_pos=starts, start_yaw=yaw, goal=goals, pool=pool,
                 pool_valid=pool_valid, ok=ok)


def sample_scene_checked(key: jax.Array, config: Config) -> Scene:
    """``sample_scene`` outside jit, raising ScenarioError when placement failed."""
    scene = sample_scene(key, config)
    if not bool(scene.ok):
        raise ScenarioError(
            f"could not place {config.world.num_agents} agents with clearance "
            f"{config.world.start_clearance} m, separation {config.world.start_separation} m and goal "
            f"distance {config.world.min_goal_distance} m among {config.world.num_obstacles} obstacles "
            f"in {config.world.candidates} candidate points; raise world.candidates or relax the world")
    return scene


# -- JSON scenario files -------------------------------------------------------------------

def _fmt(v: Any) -> str:
    """A JSON value as the file spells it (NaN / Infinity as Python's json writes them)."""
    try:
        return json.dumps(v)
    except (TypeError, ValueError):
        return repr(v)


def _finite(v: Any, field: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ScenarioError(f"{field} = {_fmt(v)} is not a finite number")
    return float(v)


def _num(entry: dict, key: str, where: str, default: float | None = None) -> float:
    """``entry[key]`` as a finite float; ``where`` is ``"FILE: agents[3]"``."""
    if key not in entry:
        if default is not None:
            return default
        raise ScenarioError(f"{where}: missing key {key!r}")
    return _finite(entry[key], f"{where}.{key}")


def _arena(d: dict, config: Config, source: str) -> tuple[float, float]:
    if "arena" not in d:
        return tuple(float(a) for a in config.world.arena)
    arena = d["arena"]
    if not isinstance(arena, list) or len(arena) != 2:
        raise ScenarioError(f"{source}: arena = {_fmt(arena)} must be [width, height] in metres")
    out = tuple(_finite(a, f"{source}: arena[{i}]") for i, a in enumerate(arena))
    for i, a in enumerate(out):
        if a <= 0:
            raise ScenarioError(f"{source}: arena[{i}] = {_fmt(arena[i])} must be > 0 m")
    return out


def _inside(p: list[float], arena: tuple[float, float], fields: tuple[str, str]) -> None:
    for field, v, half in zip(fields, p, (arena[0] / 2, arena[1] / 2)):
        if abs(v) > half + 1e-6:
            raise ScenarioError(f"{field} = {v:g} is outside the arena [{-half:g}, {half:g}] "
                                f"(arena {arena[0]:g} x {arena[1]:g} m, centred on the origin); "
                                f"move it or widen 'arena'")


def scene_from_dict(d: dict, config: Config, source: str = "<dict>", key: jax.Array | None = None) -> Scene:
    """Build a Scene from the JSON form; errors name ``source`` and the offending field.

    Every number must be finite; every start and goal must lie inside the arena (the file's
    ``arena``, else the config's); no robot may start or have its goal inside an obstacle."""
    if not isinstance(d, dict):
        raise ScenarioError(f"{source}: top level must be an object")
    for k in ("obstacles", "agents"):
        if k not in d:
            raise ScenarioError(f"{source}: missing key {k!r}")
        if not isinstance(d[k], list):
            raise ScenarioError(f"{source}: {k!r} must be a list")
    arena = _arena(d, config, source)
    world = config.world
    half_t, rad_t = shape_table(world)
    shapes, pos, yaw = [], [], []
    for i, o in enumerate(d["obstacles"]):
        where = f"{source}: obstacles[{i}]"
        if not isinstance(o, dict):
            raise ScenarioError(f"{where}: must be an object")
        if "shape" not in o:
            raise ScenarioError(f"{where}: missing key 'shape'")
        if not isinstance(o["shape"], str) or o["shape"] not in SHAPES:
            raise ScenarioError(f"{where}: unknown shape {o['shape']!r}; known shapes: {list(SHAPES)}")
        shapes.append(SHAPES.index(o["shape"]))
        pos.append([_num(o, "x", where), _num(o, "y", where)])
        yaw.append(_num(o, "yaw", where, default=0.0))
    m = len(shapes)
    shape_arr = np.array(shapes + [0] * (m == 0), np.int32)
    obs = Obstacles(
        shape=jnp.asarray(shape_arr),
        pos=jnp.asarray(np.array(pos, np.float32).reshape(-1, 2) if m else np.zeros((1, 2), np.float32)),
        yaw=jnp.asarray(np.array(yaw + [0.0] * (m == 0), np.float32)),
        half=jnp.asarray(half_t[shape_arr]), radius=jnp.asarray(rad_t[shape_arr]),
        valid=jnp.asarray(np.arange(max(m, 1)) < m))
    if world.walls:
        obs = concat_obstacles(obs, wall_obstacles(dataclasses.replace(world, arena=tuple(arena))))
    if len(d["agents"]) == 0:
        raise ScenarioError(f"{source}: 'agents' is empty")
    starts, syaw, goals = [], [], []
    for i, a in enumerate(d["agents"]):
        where = f"{source}: agents[{i}]"
        if not isinstance(a, dict):
            raise ScenarioError(f"{where}: must be an object")
        starts.append([_num(a, "x", where), _num(a, "y", where)])
        syaw.append(_num(a, "yaw", where, default=0.0))
        if "goal" not in a:
            raise ScenarioError(f"{where}: missing key 'goal'")
        g = a["goal"]
        if not isinstance(g, list) or len(g) != 2:
            raise ScenarioError(f"{where}: 'goal' must be [gx, gy], got {_fmt(g)}")
        goals.append([_finite(v, f"{where}.goal[{j}]") for j, v in enumerate(g)])
        _inside(starts[-1], arena, (f"{where}.x", f"{where}.y"))
        _inside(goals[-1], arena, (f"{where}.goal[0]", f"{where}.goal[1]"))
    starts_a = jnp.asarray(np.array(starts, np.float32))
    goals_a = jnp.asarray(np.array(goals, np.float32))
    for what, pts in (("starts", starts_a), ("has its goal", goals_a)):
        sdf = np.asarray(footprint_sdf(pts, obs)).min(-1) - config.robot.radius
        for i, s in enumerate(sdf):
            if s < 0:
                raise ScenarioError(f"{source}: agents[{i}] {what} inside an obstacle "
                                    f"(its disk overlaps a footprint by {-s:.3f} m)")
    dd = np.linalg.norm(np.array(starts)[:, None] - np.array(starts)[None], axis=-1) + np.eye(len(starts)) * 1e9
    if (dd < 2 * config.robot.radius).any():
        i, j = np.argwhere(dd < 2 * config.robot.radius)[0]
        raise ScenarioError(f"{source}: agents[{i}] and agents[{j}] start overlapping")
    key = jax.random.PRNGKey(0) if key is None else key
    world_a = dataclasses.replace(world, arena=arena)
    pool, pool_valid = sample_pool(key, obs, world_a, config.robot.radius)
    return Scene(obstacles=obs, start_pos=starts_a, start_yaw=jnp.asarray(np.array(syaw, np.float32)),
                 goal=goals_a, pool=pool, pool_valid=pool_valid, ok=jnp.asarray(True))


def _read_json(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise ScenarioError(f"scenario file {str(path)!r} does not exist")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ScenarioError(f"{path}: not valid JSON ({e})") from None


def load_scene(path: str | Path, config: Config) -> Scene:
    """Load a JSON scenario file (see the README for the form)."""
    return scene_from_dict(_read_json(path), config, source=str(path))


def load_scenario(path: str | Path, config: Config) -> tuple[Scene, Config]:
    """A scenario file's scene and ``config`` with the file's world: its ``arena`` (when given)
    and its number of agents. Raises ScenarioError naming the file for anything unusable."""
    d = _read_json(path)
    scene = scene_from_dict(d, config, source=str(path))
    world = dataclasses.replace(config.world, arena=_arena(d, config, str(path)),
                                num_agents=int(scene.start_pos.shape[0]))
    try:
        cfg = dataclasses.replace(config, world=world).validate()
    except ValueError as e:
        raise ScenarioError(f"{path}: {e}") from None
    return scene, cfg


def scene_to_dict(scene: Scene, config: Config) -> dict[str, Any]:
    """The JSON form of ``scene``; its arena is the config's, widened where starts or goals lie
    outside it (the ``circle`` layout puts the robots outside the obstacles' square)."""
    obs = jax.tree.map(np.asarray, scene.obstacles)
    pts = np.abs(np.concatenate([np.asarray(scene.start_pos), np.asarray(scene.goal)]).astype(np.float64))
    arena = [max(float(a), 2.0 * float(m)) for a, m in zip(config.world.arena, pts.max(0))]
    out = {"arena": arena, "obstacles": [], "agents": []}
    for i in range(len(obs.shape)):
        if obs.valid[i] and obs.shape[i] < len(SHAPES):
            out["obstacles"].append({"shape": SHAPES[int(obs.shape[i])], "x": float(obs.pos[i, 0]),
                                     "y": float(obs.pos[i, 1]), "yaw": float(obs.yaw[i])})
    sp, sy, g = map(np.asarray, (scene.start_pos, scene.start_yaw, scene.goal))
    for i in range(len(sp)):
        out["agents"].append({"x": float(sp[i, 0]), "y": float(sp[i, 1]), "yaw": float(sy[i]),
                              "goal": [float(g[i, 0]), float(g[i, 1])]})
    return out


def save_scene(scene: Scene, path: str | Path, config: Config) -> Path:
    path = Path(path)
    path.write_text(json.dumps(scene_to_dict(scene, config), indent=2))
    return path
