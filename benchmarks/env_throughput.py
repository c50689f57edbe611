"""Environment throughput: agent-steps per second of ``NavEnv.batch_step`` and ``jax.vmap(NavEnv.step)``.

    python benchmarks/env_throughput.py [--presets single-30,multi-10] [--envs 16,64,256]
        [--steps 256] [--repeats 3] [--no-components] [--no-jaxnav] [--quick] [--json OUT]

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

When ``jaxmarl`` is importable it also runs JaxMARL's JaxNav (LiDAR navigation, continuous
actions) with the same number of agents (10) and beams (130), E environments, the same scan
length, in the same process, and prints the ratio. ``--quick``: multi-10 and single-30 at E=64,
64 steps, 2 repeats.
"""
from __future__ import annotations

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    # one XLA host device per core, so that --devices can shard the env batch over them
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                               f" --xla_force_host_platform_device_count={os.cpu_count() or 1}").strip()

import argparse  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from benchmarks.common import compile_time, machine_info, markdown_table, timeit, write_json  # noqa: E402
from lstp_jax import rng, sensor  # noqa: E402
from lstp_jax.config import preset  # noqa: E402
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


def bench_jaxnav(num_agents: int, beams: int, num_envs: int, steps: int, repeats: int) -> dict | None:
    try:
        from jaxmarl.environments.jaxnav import JaxNav
    except Exception as e:  # pragma: no cover - optional dependency
        return {"error": f"jaxmarl not importable: {type(e).__name__}: {e}"}
    env = JaxNav(num_agents=num_agents, lidar_num_beams=beams)
    agents = env.agents

    def rollout(key):
        k0, k1 = jax.random.split(key)
        obs, state = jax.vmap(env.reset)(jax.random.split(k0, num_envs))

        def body(state, k):
            ka, ks = jax.random.split(k)
            acts = jax.random.uniform(ka, (len(agents), num_envs, 2), minval=-1.0, maxval=1.0)
            actions = {ag: acts[i] for i, ag in enumerate(agents)}
            obs, state, rew, done, info = jax.vmap(env.step)(jax.random.split(ks, num_envs), state, actions)
            # observations and rewards both feed the result: otherwise XLA drops the LiDAR work
            return state, (sum(r.sum() for r in jax.tree.leaves(rew)) + sum(o.sum() for o in jax.tree.leaves(obs)))
        _, out = jax.lax.scan(body, state, jax.random.split(k1, steps))
        return out.sum()

    run, c_s = compile_time(jax.jit(rollout), jax.random.PRNGKey(0))
    t = timeit(lambda: run(jax.random.PRNGKey(1)), repeats=repeats)
    # the timed call includes one reset of every env (small next to ``steps`` steps)
    return {"compile_s": c_s, **t, "agents": num_agents, "beams": beams, "envs": num_envs,
            "agent_steps_per_s": num_envs * num_agents * steps / t["wall_s"]}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--presets", default="single-30,multi-10")
    p.add_argument("--envs", default="16,64,256")
    p.add_argument("--steps", type=int, default=256)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--no-components", action="store_true")
    p.add_argument("--no-jaxnav", action="store_true")
    p.add_argument("--devices", default=None,
                   help="comma-separated host-device counts to shard the env batch over, besides 1 (default: all)")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    if args.quick:
        args.envs, args.steps, args.repeats = "64", 64, 2
    presets = [s for s in args.presets.split(",") if s]
    n_dev = len(jax.devices())
    dev_counts = sorted({1} | ({int(d) for d in args.devices.split(",")} if args.devices else {n_dev}))
    if max(dev_counts) > n_dev:
        p.error(f"--devices {args.devices}: only {n_dev} devices visible")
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
        m10 = [r for r in results if r["preset"] == "multi-10"]
        e = m10[-1]["envs"] if m10 else sizes[-1]
        jn = bench_jaxnav(10, 130, e, args.steps, args.repeats)
        out["jaxnav"] = jn
        if jn and "error" not in jn:
            print(f"\n### JaxNav (jaxmarl), 10 agents, 130 beams, E={e}: {jn['agent_steps_per_s']:,.0f} agent-steps/s"
                  f" (compile {jn['compile_s']:.1f} s)")
            if m10:
                ratio = m10[-1]["agent_steps_per_s"] / jn["agent_steps_per_s"]
                out["ratio_multi10_over_jaxnav"] = ratio
                print(f"NavEnv multi-10 / JaxNav at E={e}: {ratio:.2f}x")
        else:
            print(f"\nJaxNav skipped: {jn.get('error') if jn else 'unavailable'}")
    info = machine_info()
    out["machine"] = info
    print(f"\nmachine: {info['cpu']}, {info['cores']} cores, load {info['load_avg_1m']}, jax {info['jax']}")
    if args.json:
        write_json(args.json, out)
    return out


if __name__ == "__main__":
    main()
