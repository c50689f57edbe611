"""Control steps per second of PyBullet and of the JAX surrogate on the same multi-10 scene.

    python benchmarks/pybullet_speed.py [--steps 300] [--repeats 3] [--seed 0] [--batch 64] [--json OUT]

One control step = what an evaluation needs besides the policy: for PyBullet, wheel targets +
4 physics steps of 1/240 s + base poses / velocities + contact points + one ``rayTestBatch`` of
10 x 130 beams (``BulletWorld.step`` + ``poses`` + ``velocities`` + ``in_contact`` + ``scan``); for
the surrogate, ``NavEnv.step_command`` (drive, collision bisection, events, LiDAR, reward) of the
same scene with the same 10 robots. Commands: a fixed random (v, w) per robot, slow enough
(v <= 0.3 m/s) that few robots stop during the run. Rates are steps / median wall time of
``--repeats`` runs of ``--steps`` steps:

* PyBullet: one scene in one DIRECT client (it runs on one core);
* surrogate, per call: the jitted ``step_command`` called once per step (batch 1, with the
  host round trip, what a Python loop like ``pybullet_check.eval`` pays);
* surrogate, scanned: ``--steps`` steps in one jitted ``lax.scan`` (no host round trips);
* surrogate, batched: ``--batch`` copies of the scene in one vmapped, scanned call (scene-steps/s).

The ratio column is surrogate / PyBullet. The machine's load average is printed with the
numbers: on a shared CPU they move with it.
"""
from __future__ import annotations

import json
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import timeit  # noqa: E402
from lstp_jax.cli import parse  # noqa: E402
from lstp_jax.config import preset  # noqa: E402
from lstp_jax.env import NavEnv  # noqa: E402
from lstp_jax.scenario import sample_scene_checked  # noqa: E402
from pybullet_check.world import BulletWorld  # noqa: E402


def _median(xs):
    return float(np.median(np.asarray(xs)))


def bench(steps: int = 300, repeats: int = 3, seed: int = 0, batch: int = 64) -> dict:
    cfg = preset("multi-10").eval_mode().override(episode={"max_steps": 10 * steps + 10})
    scene = sample_scene_checked(jax.random.PRNGKey(seed), cfg)
    a = cfg.world.num_agents
    rng = np.random.default_rng(seed)
    cmd = np.stack([rng.uniform(0.1, 0.3, a), rng.uniform(-1.0, 1.0, a)], -1)
    out: dict = {"scene": "multi-10", "agents": a, "obstacles": cfg.world.num_obstacles, "beams": cfg.lidar.beam_count,
                 "steps": steps, "repeats": repeats, "batch": batch,
                 "machine": f"{platform.node()} {platform.machine()} {os.cpu_count()} cpu",
                 "jax": f"{jax.__version__} {jax.default_backend()}"}
    try:
        import pybullet
        out["pybullet"] = pybullet.getAPIVersion()
    except Exception:  # pragma: no cover
        pass

    # -- PyBullet ------------------------------------------------------------------------------
    times, t_phys, t_ray = [], [], []
    nrng = np.random.default_rng(1)
    for _ in range(repeats):
        w = BulletWorld(scene, cfg)
        try:
            tp = tr = 0.0
            t0 = time.perf_counter()
            for _ in range(steps):
                a0 = time.perf_counter()
                w.step(cmd)
                pos, yaw = w.poses()
                w.velocities(yaw)
                w.in_contact()
                a1 = time.perf_counter()
                w.scan(nrng, pos, yaw)
                a2 = time.perf_counter()
                tp += a1 - a0
                tr += a2 - a1
            times.append(time.perf_counter() - t0)
            t_phys.append(tp)
            t_ray.append(tr)
        finally:
            w.close()
    out["pybullet_steps_per_s"] = steps / _median(times)
    out["pybullet_physics_ms"] = 1e3 * _median(t_phys) / steps
    out["pybullet_lidar_ms"] = 1e3 * _median(t_ray) / steps

    # -- surrogate -----------------------------------------------------------------------------
    env = NavEnv(cfg)
    cmd_j = jnp.asarray(cmd, jnp.float32)
    step = jax.jit(env.step_command)
    state0, _ = env.reset_to(jax.random.PRNGKey(1), scene)
    s, *_ = step(jax.random.PRNGKey(2), state0, cmd_j)
    jax.block_until_ready(s.pos)
    keys = jax.random.split(jax.random.PRNGKey(3), steps)
    times = []
    for _ in range(repeats):
        s = state0
        t0 = time.perf_counter()
        for k in range(steps):
            s, *_ = step(keys[k], s, cmd_j)
            s.pos.block_until_ready()
        times.append(time.perf_counter() - t0)
    out["surrogate_per_call_steps_per_s"] = steps / _median(times)

    @jax.jit
    def scanned(state, keys):
        def f(st, k):
            st, *_ = env.step_command(k, st, cmd_j)
            return st, None
        return jax.lax.scan(f, state, keys)[0]

    out["surrogate_scan_steps_per_s"] = steps / timeit(lambda: scanned(state0, keys).pos, repeats=repeats)["wall_s"]

    states = jax.tree.map(lambda x: jnp.broadcast_to(x, (batch,) + x.shape), state0)
    bkeys = jax.random.split(jax.random.PRNGKey(4), batch * steps).reshape(batch, steps, -1)
    batched = jax.jit(jax.vmap(scanned))
    out["surrogate_batched_scene_steps_per_s"] = (
        batch * steps / timeit(lambda: batched(states, bkeys).pos, repeats=repeats)["wall_s"])
    pbr = out["pybullet_steps_per_s"]
    out["ratio_per_call"] = out["surrogate_per_call_steps_per_s"] / pbr
    out["ratio_scan"] = out["surrogate_scan_steps_per_s"] / pbr
    out["ratio_batched"] = out["surrogate_batched_scene_steps_per_s"] / pbr
    try:
        out["load_average"] = list(os.getloadavg())
    except OSError:  # pragma: no cover
        pass
    return out


def markdown(r: dict) -> str:
    pbr = r["pybullet_steps_per_s"]
    rows = [
        ("PyBullet (1 DIRECT client)", pbr, 1.0),
        ("surrogate, jitted step per call", r["surrogate_per_call_steps_per_s"], r["ratio_per_call"]),
        ("surrogate, lax.scan of the steps", r["surrogate_scan_steps_per_s"], r["ratio_scan"]),
        (f"surrogate, {r['batch']} scenes vmapped + scanned", r["surrogate_batched_scene_steps_per_s"], r["ratio_batched"]),
    ]
    lines = [f"Control steps per second, {r['scene']} scene ({r['agents']} robots, {r['obstacles']} obstacles, "
             f"{r['beams']} beams), {r['steps']} steps x median of {r['repeats']}:", "",
             "| simulator | scene-steps / s | x PyBullet |", "|---|---|---|"]
    for name, v, ratio in rows:
        lines.append(f"| {name} | {v:,.0f} | {ratio:.1f} |")
    lines += ["", f"PyBullet per step: physics + state queries {r['pybullet_physics_ms']:.2f} ms, "
                  f"rayTestBatch LiDAR {r['pybullet_lidar_ms']:.2f} ms. "
                  f"{r['machine']}, jax {r['jax']}; load average {', '.join(f'{x:.1f}' for x in r.get('load_average', []))}."]
    return "\n".join(lines)


@dataclass(frozen=True)
class PybulletSpeedConfig:
    """``python benchmarks/pybullet_speed.py``: every field is a flag."""

    steps: int = 300
    """control steps per timed rollout"""
    repeats: int = 3
    """timed repeats"""
    seed: int = 0
    """scene seed"""
    batch: int = 64
    """environments in the surrogate's batch"""
    json: Optional[str] = None
    """write the results as JSON here"""


def main(argv=None) -> int:
    args = parse(PybulletSpeedConfig, argv, prog="python benchmarks/pybullet_speed.py",
                 description=__doc__.split("\n\n")[0])
    if args.steps < 1 or args.repeats < 1 or args.batch < 1:
        print("error: --steps, --repeats and --batch must be >= 1", file=sys.stderr)
        return 2
    r = bench(args.steps, args.repeats, args.seed, args.batch)
    print(markdown(r))
    if args.json:
        Path(args.json).write_text(json.dumps(r, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
