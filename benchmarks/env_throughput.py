"""Environment throughput: agent-steps per second of ``NavEnv.batch_step`` and ``jax.vmap(NavEnv.step)``.

    python benchmarks/env_throughput.py [--presets single-30,multi-10] [--envs 16,64,256]
        [--steps 256] [--repeats 3] [--no-components] [--no-jaxnav] [--quick] [--json OUT]
        [--peer-only] [--peer-repeats 5] [--jaxnav-variants default,matched]
        [--peer-worlds own,jaxnav] [--jaxnav-python /work/jaxnav-venv/bin/python]

For every preset and batch size E this jit-compiles one ``lax.scan`` of ``--steps`` steps of
``NavEnv.batch_step`` with random policy-space actions (standard normal, drawn with the cheap
``lstp_jax.rng`` so that the benchmark's own random numbers are not what is timed; state donated, so the replay buffer is
updated in place) and reports agent-steps/s = E * agents * steps / wall time (median of
``--repeats`` runs after a warm-up; compile time apart). It also times the components, each
inside the same kind of scan so XLA sees what it sees in the rollout:

* ``scan``      -- ``sensor.scan`` (ray casting + noise) at perturbed poses,
* ``step_core`` -- ``vmap(NavEnv.step_core)``: the step without the scene re-draw,
* ``reset``     -- one ``NavEnv.batch_reset`` call (a whole scene re-draw of every env),

and prints each as ms per step of the batch and as a share of ``batch_step``; and
``jax.vmap(env.step)`` (the gymnax-style API) in the same harness, with its time per step as a
ratio to ``batch_step``'s. Every harness feeds the observations and rewards into its result,
so XLA cannot drop work. CPU time (of this
process) is reported next to wall time: the machine is shared and CPU time is less sensitive to
other users' load.

Each batch size runs unsharded (1 device) and with the env batch sharded over all host devices
(``jax.sharding``; the script exposes one XLA host device per core through
``--xla_force_host_platform_device_count`` unless ``XLA_FLAGS`` already sets it): XLA:CPU runs
most of the step's small fusions on one thread, and two devices run two halves of the batch
concurrently, one per core. The trainer shards its environment batch the same way
(``lstp_jax.ppo.shard_runner``).

**The peer comparison** (``--peer-only`` runs only it): NavEnv ``multi-10`` against JaxMARL's
JaxNav (LiDAR navigation, continuous (v, w) actions) at the same 10 agents, 130 beams and E
environments (the last ``--envs`` size), one ``lax.scan`` of ``--steps`` steps each, in one
process, in one harness (``_peer_rollout``):

* the same physical commands for both: v ~ U[0, 1] m/s, w ~ U[-pi/6, pi/6] rad/s, i.i.d. per
  env, agent and step, the very same numbers (``peer_commands``); |w| <= pi/6 is JaxNav's
  declared action space and inside NavEnv's |w| <= pi. NavEnv takes them through
  ``batch_step_command`` (the trainer's ``batch_step`` less the tanh squashing), JaxNav through
  ``jax.vmap(JaxNav.step)`` (its batched API, auto-reset included);
* every observation, reward and done of both summed into the result (a harness that leaves
  them unused lets XLA drop the peer's LiDAR work: the same JaxNav measured 32k agent-steps/s
  with its rewards unused against ~6k used);
* start states: NavEnv's own ``multi-10`` worlds (10 x 10 m, 35 obstacles of four shapes),
  and -- the same start states -- NavEnv on JaxNav's sampled worlds (each filled 1 m cell a
  cube, the border four 1 m walls, JaxNav's start poses and goals; ``scenes_from_jaxnav``,
  checked by ``start_scan_agreement``);
* JaxNav in its defaults (``default``: 6 m range over 360 degrees, dt 0.1 s) and with sensor and
  control period set to NavEnv's (``matched``: 4 m over 180 degrees, dt 1/60 s); its
  configuration is printed;
* compile time apart; ``--peer-repeats`` rounds (default 5, ``--quick`` 3), each round timing
  every simulator once, so that the other users' load falls on all alike; median and min.

Where jaxmarl is not importable in this interpreter (it is not a dependency: installing it may
move the jax / flax versions), ``--jaxnav-python VENV/bin/python`` runs the comparison (both
simulators, this script) in that interpreter and prints it here. ``--quick``: multi-10 and
single-30 at E=64, 64 steps, 2 repeats (3 of the peer comparison).
"""
from __future__ import annotations

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    # one XLA host device per core, so that --devices can shard the env batch over them
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                               f" --xla_force_host_platform_device_count={os.cpu_count() or 1}").strip()

import dataclasses  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Optional  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from benchmarks.common import compile_time, machine_info, markdown_table, timeit, write_json  # noqa: E402
from lstp_jax import rng, sensor  # noqa: E402
from lstp_jax.cli import cli_fail, parse  # noqa: E402
from lstp_jax.config import SHAPES, preset  # noqa: E402
from lstp_jax.dynamics import command_from_action  # noqa: E402
from lstp_jax.env import NavEnv  # noqa: E402


def _fresh(tree):
    """Copies of every leaf (the env state shares buffers, which cannot be donated twice)."""
    return jax.tree.map(lambda x: x.copy(), tree)


def _time_rollout(rollout, state, repeats: int) -> dict:
    """Compile ``rollout(state, key) -> (state, out)`` with the state donated, then time it,
    feeding each call the state the previous one returned (a fresh key each time)."""
    run, c_s = compile_time(jax.jit(rollout, donate_argnums=0), state, jax.random.PRNGKey(1))
    box = {"state": state, "i": 0}

    def call():
        box["i"] += 1
        box["state"], out = run(box["state"], jax.random.PRNGKey(box["i"]))
        return out

    return {"compile_s": c_s, **timeit(call, repeats=repeats)}


def _shard(tree, num_envs: int, devices: int):
    """Place leaves with a leading env axis split over ``devices`` host devices, others replicated."""
    from jax.sharding import Mesh, NamedSharding, PartitionSpec as P
    mesh = Mesh(jax.devices()[:devices], ("env",))
    split, rep = NamedSharding(mesh, P("env")), NamedSharding(mesh, P())
    return jax.tree.map(lambda x: jax.device_put(x, split if x.ndim and x.shape[0] == num_envs else rep), tree), split


def bench_batch_step(env: NavEnv, num_envs: int, steps: int, repeats: int, devices: int = 1) -> dict:
    a = env.num_agents
    split = None

    def rollout(state, key):
        def body(state, k):
            k1, k2 = jax.random.split(k)
            action = rng.normal(k1, 0, (num_envs, a, 2))
            if split is not None:
                action = jax.lax.with_sharding_constraint(action, split)
            state, obs, rew, done, _ = env.batch_step(k2, state, action)
            return state, rew.sum() + done.sum() + obs.scans[..., -1, :].sum() + obs.goal.sum()
        state, out = jax.lax.scan(body, state, jax.random.split(key, steps))
        return state, out.sum()

    state, _ = env.batch_reset(jax.random.PRNGKey(0), num_envs)
    state = _fresh(state)
    if devices > 1:
        state, split = _shard(state, num_envs, devices)
    return {"devices": devices, **_time_rollout(rollout, state, repeats)}


def bench_vmap_step(env: NavEnv, num_envs: int, steps: int, repeats: int) -> dict:
    """``jax.vmap(env.step)``: the gymnax-style API of the README, same actions and consumption
    as ``bench_batch_step`` (observations and rewards feed the result)."""
    a = env.num_agents

    def rollout(state, key):
        def body(state, k):
            k1, k2 = jax.random.split(k)
            action = rng.normal(k1, 0, (num_envs, a, 2))
            state, obs, rew, done, _ = jax.vmap(env.step)(jax.random.split(k2, num_envs), state, action)
            return state, rew.sum() + done.sum() + obs.scans[..., -1, :].sum() + obs.goal.sum()
        state, out = jax.lax.scan(body, state, jax.random.split(key, steps))
        return state, out.sum()

    state, _ = env.batch_reset(jax.random.PRNGKey(0), num_envs)
    return _time_rollout(rollout, _fresh(state), repeats)


def bench_step_core(env: NavEnv, num_envs: int, steps: int, repeats: int) -> dict:
    a = env.num_agents
    rb = env.config.robot

    def rollout(state, key):
        def body(state, k):
            k1, k2 = jax.random.split(k)
            action = rng.normal(k1, 0, (num_envs, a, 2))
            cmd = command_from_action(action, rb.v_max, rb.w_max)
            state, _, rew, _, _ = jax.vmap(env.step_core)(jax.random.split(k2, num_envs), state, cmd)
            return state, rew.sum()
        state, out = jax.lax.scan(body, state, jax.random.split(key, steps))
        return state, out.sum()

    state, _ = env.batch_reset(jax.random.PRNGKey(0), num_envs)
    return _time_rollout(rollout, _fresh(state), repeats)


def bench_scan(env: NavEnv, num_envs: int, steps: int, repeats: int) -> dict:
    cfg = env.config
    state, _ = env.batch_reset(jax.random.PRNGKey(0), num_envs)

    def rollout(pos, yaw, obs, key):
        def body(carry, k):
            p, y = carry
            z = jax.vmap(lambda kk, pp, yy, oo: sensor.scan(kk, pp, yy, oo, cfg.lidar, cfg.robot.radius))(
                jax.random.split(k, num_envs), p, y, obs)
            return (p + 0.005 * jnp.cos(z[..., :2]), y + 0.01), z[..., 0].sum()
        _, out = jax.lax.scan(body, (pos, yaw), jax.random.split(key, steps))
        return out.sum()

    args = (state.pos, state.yaw, state.scene.obstacles, jax.random.PRNGKey(1))
    run, c_s = compile_time(jax.jit(rollout), *args)
    return {"compile_s": c_s, **timeit(lambda: run(*args), repeats=repeats)}


def bench_reset(env: NavEnv, num_envs: int, repeats: int) -> dict:
    run, c_s = compile_time(jax.jit(lambda k: env.batch_reset(k, num_envs)), jax.random.PRNGKey(0))
    return {"compile_s": c_s, **timeit(lambda: run(jax.random.PRNGKey(3)), repeats=repeats)}


# -- the peer comparison: NavEnv against JaxMARL's JaxNav ------------------------------------------
#
# One harness for both simulators (``_peer_rollout``): the same physical command distribution
# drawn from the same keys, every observation and reward (and done) summed into the result so
# that XLA cannot drop either side's LiDAR or reward work, the state donated and passed on from
# call to call, compile time measured apart, and the repeats interleaved (round r times every
# simulator once) so that the other users' load on this shared machine falls on all of them alike.

PEER_V_MAX = 1.0
"""m/s: v ~ U[0, PEER_V_MAX]; both simulators allow [0, 1] m/s."""
PEER_W_MAX = math.pi / 6
"""rad/s: w ~ U[-PEER_W_MAX, PEER_W_MAX]; the intersection of NavEnv's |w| <= pi and JaxNav's
declared action space |w| <= pi/6 (its dynamics clip at max_w = 0.6)."""

JAXNAV_VARIANTS: dict[str, dict] = {
    # JaxNav's own defaults, apart from the agent and beam counts of multi-10
    "default": {},
    # the sensor and control period set to NavEnv's where JaxNav's constructor allows: a 4 m
    # range over a 180 degree field of view (130 beams, ray-marched at JaxNav's 0.05 m: 80
    # samples a beam instead of 120), dt = 1/60 s, acceleration limits of NavEnv's wheels
    # (6 m/s^2; 6 * 2 / 0.16 = 75 rad/s^2)
    "matched": {"lidar_max_range": 4.0, "lidar_angle_factor": 0.5, "dt": 1.0 / 60.0,
                "max_v_acc": 6.0, "max_w_acc": 75.0},
}


def peer_commands(key: jax.Array, num_envs: int, agents: int) -> jax.Array:
    """(E, A, 2) physical commands (v, w), v ~ U[0, PEER_V_MAX], w ~ U[-PEER_W_MAX, PEER_W_MAX],
    i.i.d. per env, agent and step (``lstp_jax.rng``: the same numbers for both simulators)."""
    u = rng.uniform(key, 0, (num_envs, agents, 2))
    return jnp.stack([PEER_V_MAX * u[..., 0], PEER_W_MAX * (2.0 * u[..., 1] - 1.0)], -1)


def _peer_rollout(step, consume, num_envs: int, agents: int, steps: int):
    """``rollout(state, key) -> (state, total)``: ``steps`` steps of ``step(key, state, cmd) ->
    (state, outputs)`` in a ``lax.scan``, ``consume(outputs)`` (a scalar) summed over the steps."""
    def rollout(state, key):
        def body(state, k):
            ka, ks = jax.random.split(k)
            state, outs = step(ks, state, peer_commands(ka, num_envs, agents))
            return state, consume(outs)
        state, out = jax.lax.scan(body, state, jax.random.split(key, steps))
        return state, out.sum()
    return rollout


def _sum_leaves(tree) -> jax.Array:
    return sum(jnp.sum(x.astype(jnp.float32)) for x in jax.tree.leaves(tree))


def navenv_peer(env: NavEnv, num_envs: int, steps: int, state=None):
    """(rollout, initial state) of ``NavEnv.batch_step_command`` in the peer harness."""
    def step(k, state, cmd):
        state, obs, rew, done, _ = env.batch_step_command(k, state, cmd)
        return state, (obs.scans[..., -1, :], obs.goal, obs.vel, rew, done)
    if state is None:
        state, _ = env.batch_reset(jax.random.PRNGKey(0), num_envs)
    return _peer_rollout(step, _sum_leaves, num_envs, env.num_agents, steps), _fresh(state)


def make_jaxnav(variant: str, num_agents: int = 10, beams: int = 130):
    from jaxmarl.environments.jaxnav import JaxNav
    return JaxNav(num_agents=num_agents, lidar_num_beams=beams, **JAXNAV_VARIANTS[variant])


def jaxnav_peer(env, num_envs: int, steps: int, state=None, auto_reset: bool = True):
    """(rollout, initial state) of ``jax.vmap(JaxNav.step)`` (its documented batched API, auto-reset
    included: a reset is computed every step and selected where the episode ended) in the peer
    harness; commands go in as JaxNav's continuous (v, w) actions. ``auto_reset=False``:
    ``JaxNav.step_env``, the step alone (finished episodes are not restarted)."""
    agents = env.agents
    fn = env.step if auto_reset else env.step_env

    def step(k, state, cmd):
        actions = {ag: cmd[:, i] for i, ag in enumerate(agents)}
        obs, state, rew, done, _ = jax.vmap(fn)(jax.random.split(k, num_envs), state, actions)
        return state, (obs, rew, done)
    if state is None:
        _, state = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), num_envs))
    return _peer_rollout(step, _sum_leaves, num_envs, len(agents), steps), _fresh(state)


def jaxnav_config(env) -> dict:
    """What a JaxNav instance simulates (read from the instance, not assumed)."""
    m = env.map_obj
    n_clutter = int(m.n_clutter)
    free = int(m.free_grids)
    samples = int(env.lidar_ranges.shape[0])
    return {
        "map_id": type(m).__name__, "map_size_m": [float(m.width * m.cell_size), float(m.height * m.cell_size)],
        "cell_m": float(m.cell_size), "border_walls": "1 cell thick, all four sides",
        "free_cells": free, "filled_cells": f"uniform integer in [0, {n_clutter - 1}] (fill {m.fill})",
        "mean_filled_cells": (n_clutter - 1) / 2, "mean_obstacle_share_of_interior": (n_clutter - 1) / 2 / free,
        "agents": env.num_agents, "agent_shape": "square 0.5 x 0.5 m" if hasattr(m, "agent_coords") else "disk",
        "agent_rad": float(env.rad), "dt_s": float(env.dt),
        "lidar_beams": int(env.lidar_num_beams), "lidar_range_m": float(env.lidar_max_range),
        "lidar_fov_deg": float(2 * 180 * env.lidar_angle_factor), "lidar_resolution_m": float(env.lidar_range_resolution),
        "lidar_samples_per_beam": samples,
        "v_range": [float(env.min_v), float(env.max_v)], "w_clip": float(env.max_w),
        "v_acc": float(env.max_v_acc), "w_acc": float(env.max_w_acc), "max_steps": int(env.max_steps),
        "evaporating": bool(env.evaporating), "act_type": env._act_type,
    }


def navenv_world(cfg) -> dict:
    w = cfg.world
    return {"arena_m": list(w.arena), "obstacles": w.num_obstacles, "shapes": list(w.shapes), "walls": w.walls,
            "agents": w.num_agents, "robot": f"disk r={cfg.robot.radius} m", "dt_s": cfg.robot.dt,
            "lidar_beams": cfg.lidar.beam_count, "lidar_range_m": cfg.lidar.max_range,
            "lidar_fov_deg": math.degrees(cfg.lidar.fov), "episode": "train mode: replay / re-spawn after collisions"}


def covered_share(obstacles, half_extent: tuple[float, float], step: float = 0.05) -> float:
    """Mean share of the region |x| <= hx, |y| <= hy covered by obstacle footprints, over every
    scene of a batch (a grid of points ``step`` apart; overlaps counted once)."""
    from lstp_jax.geometry import footprint_sdf
    hx, hy = half_extent
    xs = jnp.arange(-hx + step / 2, hx, step)
    ys = jnp.arange(-hy + step / 2, hy, step)
    pts = jnp.stack(jnp.meshgrid(xs, ys), -1).reshape(-1, 2)
    inside = jax.lax.map(lambda o: jnp.mean(jnp.min(footprint_sdf(pts, o), -1) <= 0.0), obstacles)
    return float(jnp.mean(inside))


def scenes_from_jaxnav(jn_env, jn_state, cfg, key: jax.Array):
    """NavEnv scenes (batched) of JaxNav's sampled worlds: each filled interior cell a 1 m cube,
    the border a 1 m wall on each side, JaxNav's start poses and goals; coordinates shifted so
    that the map's centre is NavEnv's origin. Every scene has ``n_clutter`` cube slots (the unused
    ones invalid, ray-cast all the same) plus 4 walls, so they stack."""
    from lstp_jax.scenario import sample_pool
    from lstp_jax.types import WALL_SHAPE_ID, Obstacles, Scene
    m = jn_env.map_obj
    w, h = int(m.width), int(m.height)
    assert float(m.cell_size) == 1.0
    slots = int(m.n_clutter)
    c = jnp.asarray([w / 2, h / 2], jnp.float32)

    def one(map_data, pos, theta, goal, k):
        inner = map_data[1:-1, 1:-1].reshape(-1)  # row-major [y, x]
        order = jnp.argsort(-inner, stable=True)[:slots]
        valid = inner[order] > 0
        cx = (order % (w - 2) + 1).astype(jnp.float32) + 0.5
        cy = (order // (w - 2) + 1).astype(jnp.float32) + 0.5
        cubes = Obstacles(shape=jnp.full((slots,), SHAPES.index("cube"), jnp.int32),
                          pos=jnp.stack([cx, cy], -1) - c, yaw=jnp.zeros((slots,)),
                          half=jnp.full((slots, 2), 0.5), radius=jnp.zeros((slots,)), valid=valid)
        wpos = jnp.asarray([[w / 2, 0.5], [w / 2, h - 0.5], [0.5, h / 2], [w - 0.5, h / 2]], jnp.float32) - c
        whalf = jnp.asarray([[w / 2, 0.5], [w / 2, 0.5], [0.5, h / 2], [0.5, h / 2]], jnp.float32)
        walls = Obstacles(shape=jnp.full((4,), WALL_SHAPE_ID, jnp.int32), pos=wpos, yaw=jnp.zeros((4,)),
                          half=whalf, radius=jnp.zeros((4,)), valid=jnp.ones((4,), bool))
        obs = jax.tree.map(lambda a, b: jnp.concatenate([a, b], 0), cubes, walls)
        pool, pool_valid = sample_pool(k, obs, cfg.world, cfg.robot.radius)
        return Scene(obstacles=obs, start_pos=pos - c, start_yaw=theta, goal=goal - c, pool=pool,
                     pool_valid=pool_valid, ok=jnp.array(True))

    e = jn_state.pos.shape[0]
    return jax.vmap(one)(jn_state.map_data, jn_state.pos, jn_state.theta, jn_state.goal, jax.random.split(key, e))


def jaxnav_world_config(jn_env, base):
    """``base`` with JaxNav's world size and a generator of the same obstacle-slot count (it only
    matters for a re-draw at max_steps, which the benchmark does not reach)."""
    m = jn_env.map_obj
    return base.override(name=f"{base.name}@jaxnav-world",
                         world={"arena": (float(m.width), float(m.height)), "num_obstacles": int(m.n_clutter),
                                "shapes": ("cube",), "walls": True, "num_agents": jn_env.num_agents})


def _time_interleaved(entries: dict, repeats: int) -> dict:
    """``entries[name] = (rollout, state)``: compile each (state donated), warm each up once, then
    ``repeats`` rounds that time every entry once; median and min of wall and CPU seconds."""
    import statistics
    import time
    runs = {}
    for name, (rollout, state) in entries.items():
        run, c_s = compile_time(jax.jit(rollout, donate_argnums=0), state, jax.random.PRNGKey(1))
        runs[name] = {"run": run, "state": state, "compile_s": c_s, "wall": [], "cpu": [], "i": 0}
        print(f"  peer: compiled {name} in {c_s:.1f} s", file=sys.stderr, flush=True)

    def call(r):
        r["i"] += 1
        r["state"], out = r["run"](r["state"], jax.random.PRNGKey(r["i"]))
        return jax.block_until_ready(out)

    for r in runs.values():
        call(r)  # warm-up
    for rep in range(repeats):
        for name, r in runs.items():
            t0, c0 = time.perf_counter(), time.process_time()
            out = call(r)
            r["wall"].append(time.perf_counter() - t0)
            r["cpu"].append(time.process_time() - c0)
            if not bool(jnp.isfinite(out)):
                raise RuntimeError(f"{name}: non-finite consumed output {out}")
        print(f"  peer: round {rep + 1}/{repeats}: " + ", ".join(f"{n} {r['wall'][-1]:.2f} s" for n, r in runs.items()),
              file=sys.stderr, flush=True)
    return {name: {"compile_s": r["compile_s"], "wall_s": statistics.median(r["wall"]), "wall_min_s": min(r["wall"]),
                   "cpu_s": statistics.median(r["cpu"]), "cpu_min_s": min(r["cpu"]), "wall_all_s": r["wall"],
                   "cpu_all_s": r["cpu"], "repeats": repeats} for name, r in runs.items()}


def start_scan_agreement(jn_env, jn_state, nav_env, nav_state) -> dict:
    """Sanity check of the converted worlds: the map part of JaxNav's LiDAR (its own
    ``check_point_map_collision`` at its march points) against NavEnv's noise-free ray cast at
    the same start poses, robots left out of both (JaxNav's are 0.5 m squares, NavEnv's 0.18 m
    disks), over the beams that hit within range in both. JaxNav marches at
    ``lidar_range_resolution``, so agreement is to about that. Meaningful where both sensors have
    the same beam angles and range (variant "matched")."""
    import numpy as np
    from lstp_jax.geometry import lidar_scan
    cfg = nav_env.config
    ranges = jn_env.lidar_ranges

    def jaxnav_map_scan(pos, theta, map_data):  # (A, B)
        ang = theta[:, None] + jn_env.lidar_angles[None, :]  # (A, B)
        pts = pos[:, None, None, :] + ranges[None, None, :, None] * jnp.stack([jnp.cos(ang), jnp.sin(ang)], -1)[:, :, None, :]
        hit = jax.vmap(jn_env.map_obj.check_point_map_collision, in_axes=(0, None))(pts.reshape(-1, 2), map_data)
        hit = hit.reshape(pts.shape[:3])
        return jnp.where(jnp.any(hit, -1), ranges[jnp.argmax(hit, -1)], jnp.inf)

    jz = np.asarray(jax.vmap(jaxnav_map_scan)(jn_state.pos, jn_state.theta, jn_state.map_data))
    scn = nav_state.scene
    no_robots = jnp.zeros((nav_env.num_agents,), bool)
    nz = np.asarray(jax.vmap(lambda p, y, o: lidar_scan(p, y, o, sensor.beam_angles(cfg.lidar), cfg.lidar.max_range,
                                                        cfg.robot.radius, no_robots))(
        scn.start_pos, scn.start_yaw, scn.obstacles))
    rmax = min(cfg.lidar.max_range, float(jn_env.lidar_max_range))
    both = (jz < rmax - 0.1) & (nz < rmax - 0.1)
    either = (jz < rmax - 0.1) | (nz < rmax - 0.1)
    d = np.abs(jz - nz)[both]
    return {"beams": int(jz.size), "hit_in_both": int(both.sum()), "hit_in_one_only": int((either & ~both).sum()),
            "median_abs_diff_m": float(np.median(d)) if d.size else float("nan"),
            "p99_abs_diff_m": float(np.percentile(d, 99)) if d.size else float("nan"),
            "max_abs_diff_m": float(d.max()) if d.size else float("nan")}


def bench_peer(num_envs: int, steps: int, repeats: int, variants=("default", "matched"),
               worlds=("own", "jaxnav"), jaxnav_no_reset: bool = True) -> dict:
    """NavEnv multi-10 against JaxNav, 10 agents, 130 beams, ``num_envs`` envs, in one process."""
    try:
        import jaxmarl  # noqa: F401
    except Exception as e:  # pragma: no cover - optional dependency
        return {"error": f"jaxmarl not importable: {type(e).__name__}: {e}"}
    import importlib.metadata as md
    base = preset("multi-10")
    a = base.world.num_agents
    entries, configs, notes = {}, {}, {}
    jn = {v: make_jaxnav(v, a, base.lidar.beam_count) for v in variants}
    jn_states = {v: jax.vmap(jn[v].reset)(jax.random.split(jax.random.PRNGKey(0), num_envs))[1] for v in variants}
    dts = {}
    if "own" in worlds:
        env = NavEnv(base)
        entries["NavEnv multi-10"] = navenv_peer(env, num_envs, steps)
        configs["NavEnv multi-10"] = {**navenv_world(base), "covered_share_of_arena": covered_share(
            entries["NavEnv multi-10"][1].scene.obstacles, tuple(x / 2 for x in base.world.arena))}
        dts["NavEnv multi-10"] = base.robot.dt
    if "jaxnav" in worlds:
        v0 = variants[0]
        cfg = jaxnav_world_config(jn[v0], base)
        env_w = NavEnv(cfg)
        scenes = scenes_from_jaxnav(jn[v0], jn_states[v0], cfg, jax.random.PRNGKey(2))
        nav_state, _ = jax.vmap(env_w.reset_to)(jax.random.split(jax.random.PRNGKey(3), num_envs), scenes)
        name = "NavEnv on JaxNav's worlds"
        entries[name] = navenv_peer(env_w, num_envs, steps, nav_state)
        interior = (jn[v0].map_obj.width / 2 - 1, jn[v0].map_obj.height / 2 - 1)
        configs[name] = {**navenv_world(cfg), "world": f"JaxNav's sampled maps and start states (variant {v0!r})",
                         "obstacles": f"{int(jn[v0].map_obj.n_clutter)} cube slots (filled cells) + 4 border walls",
                         "covered_share_of_interior": covered_share(scenes.obstacles, interior)}
        dts[name] = cfg.robot.dt
        if "matched" in variants:
            # the same map/starts seen by the matched JaxNav sensor (the reset keys are the same)
            notes["start_scan_agreement"] = start_scan_agreement(jn["matched"], jn_states["matched"], env_w, nav_state)
    for v in variants:
        name = f"JaxNav ({v})"
        entries[name] = jaxnav_peer(jn[v], num_envs, steps, jn_states[v])
        inner = jn_states[v].map_data[:, 1:-1, 1:-1]
        configs[name] = {**jaxnav_config(jn[v]), "covered_share_of_interior": float(jnp.mean(inner))}
        dts[name] = float(jn[v].dt)
    if jaxnav_no_reset and "default" in variants:
        # how much of JaxNav's step is its every-step auto-reset (NavEnv's batch_step re-draws
        # only on steps where an env truncates)
        name = "JaxNav (default, step_env: no auto-reset)"
        entries[name] = jaxnav_peer(jn["default"], num_envs, steps, jn_states["default"], auto_reset=False)
        configs[name] = "as JaxNav (default); JaxNav.step_env instead of JaxNav.step"
        dts[name] = float(jn["default"].dt)
    res = _time_interleaved(entries, repeats)
    for name, r in res.items():
        n = num_envs * a * steps
        r.update(agent_steps_per_s=n / r["wall_s"], agent_steps_per_s_best=n / r["wall_min_s"],
                 agent_steps_per_s_cpu=n / r["cpu_s"], dt_s=dts[name],
                 robot_seconds_per_s=n * dts[name] / r["wall_s"])
    return {"envs": num_envs, "agents": a, "beams": base.lidar.beam_count, "steps": steps, "repeats": repeats,
            "jaxmarl": md.version("jaxmarl"), "jax": jax.__version__, "python": sys.executable,
            "order": list(entries), "results": res, "configs": configs, **notes,
            "commands": f"v ~ U[0, {PEER_V_MAX}] m/s, w ~ U[-{PEER_W_MAX:.4f}, {PEER_W_MAX:.4f}] rad/s, i.i.d. per "
                        "env/agent/step, the same numbers for every simulator"}


def print_peer(pr: dict) -> None:
    import json
    if "error" in pr:
        print(f"\nJaxNav skipped: {pr['error']}")
        return
    res = pr["results"]
    order = pr.get("order", list(res))
    jaxnavs = [n for n in order if n.startswith("JaxNav")]
    navs = [n for n in order if not n.startswith("JaxNav")]
    print(f"\n### NavEnv against JaxNav (jaxmarl {pr['jaxmarl']}), {pr['agents']} agents, {pr['beams']} beams, "
          f"E={pr['envs']}, lax.scan of {pr['steps']} steps, {pr['repeats']} interleaved repeats, one process "
          f"({pr['python']}, jax {pr['jax']})\n")
    print(f"commands: {pr['commands']}; observations, rewards and dones of both consumed\n")
    rows = [{"sim": n, "rate": r["agent_steps_per_s"], "best": r["agent_steps_per_s_best"],
             "cpu": r["agent_steps_per_s_cpu"], "ms": r["wall_s"] / pr["steps"] * 1e3,
             "compile": r["compile_s"], "runs": " ".join(f"{x:.2f}" for x in r["wall_all_s"]),
             "dt": f"{r['dt_s']:.4g}", "simt": r["robot_seconds_per_s"]} for n, r in ((n, res[n]) for n in order)]
    print(markdown_table(rows, ["sim", "rate", "best", "cpu", "ms", "compile", "runs", "dt", "simt"],
                         ["simulator", "agent-steps/s (wall, median)", "(wall, best run)", "(CPU time, median)",
                          "ms / batch step", "compile s", "wall s of each repeat", "dt s",
                          "simulated robot-s / s (median)"]))
    ratio_rows = []
    for a in navs:
        for b in jaxnavs:
            ra, rb = res[a], res[b]
            ratio_rows.append({"pair": f"{a} / {b}", "median": rb["wall_s"] / ra["wall_s"],
                               "best": rb["wall_min_s"] / ra["wall_min_s"], "cpu": rb["cpu_s"] / ra["cpu_s"],
                               "simt": ra["robot_seconds_per_s"] / rb["robot_seconds_per_s"]})
    print("\n" + markdown_table(ratio_rows, ["pair", "median", "best", "cpu", "simt"],
                                ["ratio of agent-steps/s", "wall, median", "wall, best runs", "CPU time, median",
                                 "ratio of simulated robot-s / s (wall, median)"]))
    if "NavEnv multi-10" in res and "JaxNav (default)" in res:
        r = res["JaxNav (default)"]["wall_s"] / res["NavEnv multi-10"]["wall_s"]
        print(f"\nNavEnv multi-10 / JaxNav (default) at E={pr['envs']}: {r:.1f}x (agent-steps/s, wall, median of "
              f"{pr['repeats']})")
    print("\nconfigurations:")
    for n in order:
        c = pr["configs"][n]
        print(f"- {n}: " + (c if isinstance(c, str) else json.dumps(c, default=str)))
    if "start_scan_agreement" in pr:
        print(f"- start scans, NavEnv vs JaxNav (matched) on the same worlds and poses: "
              f"{json.dumps(pr['start_scan_agreement'])}")


def run_peer_elsewhere(python: str, args) -> dict:
    """The peer comparison in another interpreter (one with jaxmarl) running this same script."""
    import json
    import subprocess
    import tempfile
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "peer.json"
        cmd = [python, str(Path(__file__).resolve()), "--peer-only", "--envs", args.envs.split(",")[-1],
               "--steps", str(args.steps), "--peer-repeats", str(args.peer_repeats),
               "--jaxnav-variants", args.jaxnav_variants, "--peer-worlds", args.peer_worlds, "--json", str(out)]
        cmd += ["--no-jaxnav-step-env"] if args.no_jaxnav_step_env else []
        print(f"  peer: running {' '.join(cmd)}", file=sys.stderr, flush=True)
        subprocess.run(cmd, check=True, stdout=sys.stderr)
        data = json.loads(out.read_text())
        return {**data["peer"], "machine": data["machine"]}


@dataclass(frozen=True)
class EnvThroughputConfig:
    """``python benchmarks/env_throughput.py``: every field is a flag (comma lists as in ``--envs 16,64,256``)."""

    presets: str = "single-30,multi-10"
    """comma-separated presets to time"""
    envs: str = "16,64,256"
    """comma-separated batch sizes (environments)"""
    steps: int = 256
    """steps per timed lax.scan"""
    repeats: int = 3
    """timed repeats (median and min reported)"""
    no_components: bool = False
    """leave out the per-component timings (scan, step_core, reset)"""
    no_jaxnav: bool = False
    """leave out the JaxNav peer comparison"""
    devices: Optional[str] = None
    """comma-separated host-device counts to shard the env batch over, besides 1 (None: all)"""
    peer_only: bool = False
    """only the NavEnv / JaxNav comparison (at the last --envs size)"""
    peer_repeats: int = 5
    """interleaved repeats of the peer comparison"""
    jaxnav_variants: str = "default,matched"
    """comma-separated JaxNav configurations to run (JAXNAV_VARIANTS: default, matched, ...)"""
    peer_worlds: str = "own,jaxnav"
    """NavEnv worlds: own (multi-10's generator), jaxnav (JaxNav's sampled maps and starts)"""
    no_jaxnav_step_env: bool = False
    """leave out the JaxNav row without auto-reset (JaxNav.step_env)"""
    jaxnav_python: Optional[str] = None
    """where jaxmarl is not importable here: an interpreter that has it (e.g. a venv's bin/python, with
    this project's dependencies, tyro included), which runs the peer comparison (both simulators, this
    script) in one process"""
    quick: bool = False
    """a short run: --envs 64 --steps 64 --repeats 2 --peer-repeats 3"""
    json: Optional[str] = None
    """write the results as JSON here"""


def main(argv=None) -> dict:
    args = parse(EnvThroughputConfig, argv, prog="python benchmarks/env_throughput.py",
                 description=__doc__.split("\n")[0])
    if args.quick:
        args = dataclasses.replace(args, envs="64", steps=64, repeats=2, peer_repeats=3)
    bad = set(args.jaxnav_variants.split(",")) - set(JAXNAV_VARIANTS)
    if bad:
        raise SystemExit(cli_fail(f"--jaxnav-variants: unknown {sorted(bad)}; known {sorted(JAXNAV_VARIANTS)}"))
    if set(args.peer_worlds.split(",")) - {"own", "jaxnav"}:
        raise SystemExit(cli_fail("--peer-worlds: own and/or jaxnav"))
    if args.peer_only:
        return _peer_main(args)
    presets = [s for s in args.presets.split(",") if s]
    n_dev = len(jax.devices())
    dev_counts = sorted({1} | ({int(d) for d in args.devices.split(",")} if args.devices else {n_dev}))
    if max(dev_counts) > n_dev:
        raise SystemExit(cli_fail(f"--devices {args.devices}: only {n_dev} devices visible"))
    sizes = [int(s) for s in args.envs.split(",") if s]
    rows, comp_rows, vmap_rows, results = [], [], [], []
    for name in presets:
        env = NavEnv(preset(name))
        a = env.num_agents
        for e in sizes:
            rec = {"preset": name, "envs": e, "agents": a, "steps": args.steps}
            for d in dev_counts:
                if e % d:
                    continue
                r = bench_batch_step(env, e, args.steps, args.repeats, d)
                rate = e * a * args.steps / r["wall_s"]
                key = "" if d == 1 else f"_{d}dev"
                rec.update({f"batch_step{key}": r, f"agent_steps_per_s{key}": rate,
                            f"agent_steps_per_s_cpu{key}": e * a * args.steps / r["cpu_s"],
                            f"agent_steps_per_s_best{key}": e * a * args.steps / r["wall_min_s"]})
                rows.append({"preset": name, "envs": e, "devices": d, "agents": e * a, "rate": rate,
                             "best": e * a * args.steps / r["wall_min_s"], "rate_cpu": e * a * args.steps / r["cpu_s"],
                             "ms": r["wall_s"] / args.steps * 1e3, "compile": r["compile_s"]})
                print(f"  {name} E={e} devices={d}: {rate:,.0f} agent-steps/s", file=sys.stderr, flush=True)
            r = rec["batch_step"]
            vm = bench_vmap_step(env, e, args.steps, args.repeats)
            rec["vmap_step"] = vm
            rec["vmap_over_batch_time"] = vm["wall_s"] / r["wall_s"]
            vmap_rows.append({"preset": name, "envs": e, "batch": e * a * args.steps / r["wall_s"],
                              "vmap": e * a * args.steps / vm["wall_s"], "ratio": vm["wall_s"] / r["wall_s"],
                              "ratio_cpu": vm["cpu_s"] / r["cpu_s"]})
            print(f"  {name} E={e} vmap(step): {e * a * args.steps / vm['wall_s']:,.0f} agent-steps/s",
                  file=sys.stderr, flush=True)
            if not args.no_components:
                sc = bench_scan(env, e, args.steps, args.repeats)
                co = bench_step_core(env, e, args.steps, args.repeats)
                rs = bench_reset(env, e, args.repeats)
                rec.update(scan=sc, step_core=co, reset=rs)
                step_ms = r["cpu_s"] / args.steps * 1e3
                for comp, v, per in (("scan", sc, args.steps), ("step_core", co, args.steps), ("reset", rs, 1)):
                    ms = v["cpu_s"] / per * 1e3
                    comp_rows.append({"preset": name, "envs": e, "component": comp, "ms": v["wall_s"] / per * 1e3,
                                      "cpu_ms": ms, "share": 100 * ms / step_ms, "compile": v["compile_s"]})
            results.append(rec)
    out = {"steps": args.steps, "repeats": args.repeats, "results": results}
    print("\n### NavEnv.batch_step throughput (lax.scan of %d steps, random actions)\n" % args.steps)
    print(markdown_table(rows, ["preset", "envs", "devices", "agents", "rate", "best", "rate_cpu", "ms", "compile"],
                         ["preset", "envs", "host devices", "agents in batch", "agent-steps/s (wall, median)",
                          "agent-steps/s (wall, best run)", "agent-steps/s (CPU time)",
                          "ms / batch step", "compile s"]))
    print("\n### The documented API: jax.vmap(env.step) against batch_step (1 device, same harness)\n")
    print(markdown_table(vmap_rows, ["preset", "envs", "batch", "vmap", "ratio", "ratio_cpu"],
                         ["preset", "envs", "batch_step agent-steps/s", "vmap(step) agent-steps/s",
                          "vmap / batch time per step (wall)", "(CPU time)"]))
    if comp_rows:
        print("\n### Components (ms per batch step; reset: ms per call; share of batch_step CPU time)\n")
        print(markdown_table(comp_rows, ["preset", "envs", "component", "ms", "cpu_ms", "share", "compile"],
                             ["preset", "envs", "component", "wall ms", "CPU ms", "% of batch_step", "compile s"]))
    if not args.no_jaxnav:
        out["peer"] = _peer(args)
        print_peer(out["peer"])
    info = machine_info()
    out["machine"] = info
    print(f"\nmachine: {info['cpu']}, {info['cores']} cores, load {info['load_avg_1m']}, jax {info['jax']}")
    if args.json:
        write_json(args.json, out)
    return out


def _peer(args) -> dict:
    variants = tuple(v for v in args.jaxnav_variants.split(",") if v)
    worlds = tuple(w for w in args.peer_worlds.split(",") if w)
    e = int(args.envs.split(",")[-1])
    try:
        import jaxmarl  # noqa: F401
    except Exception:
        if args.jaxnav_python:
            return run_peer_elsewhere(args.jaxnav_python, args)
    return bench_peer(e, args.steps, args.peer_repeats, variants, worlds, not args.no_jaxnav_step_env)


def _peer_main(args) -> dict:
    out = {"steps": args.steps, "peer": _peer(args)}
    print_peer(out["peer"])
    info = machine_info()
    out["machine"] = info
    print(f"\nmachine: {info['cpu']}, {info['cores']} cores, load {info['load_avg_1m']}, jax {info['jax']}, "
          f"python {sys.executable}")
    if args.json:
        write_json(args.json, out)
    return out


if __name__ == "__main__":
    main()
