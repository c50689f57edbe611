"""Throughput of the Gymnasium / PettingZoo wrappers (``lstp_jax.wrappers``), numpy in and out.

    python benchmarks/wrapper_throughput.py [--config single-30] [--envs 1,16,64,256]
        [--steps 300] [--repeats 3] [--no-single] [--json OUT]

For each batch size E: ``NavVectorEnv(config, num_envs=E)``, reset, a warm-up (compilation and
one autoreset), then ``--steps`` calls of ``step(actions)`` with pre-drawn uniform actions in
[-1, 1] (episodes end and autoreset as they do; random driving collides often); env-steps/s =
E * steps / wall time (median of ``--repeats``). Beside it, the same jitted
``NavEnv.batch_step_command`` called from a Python loop on device arrays, with no numpy
conversion and no autoreset (``raw``): the ratio is what the numpy interface costs. Also one
robot through ``NavGymEnv`` and the ten robots of ``multi-10`` through ``NavParallelEnv``
(agent-steps/s), unless ``--no-single``.
"""
from __future__ import annotations

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Optional  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks.common import machine_info, markdown_table, write_json  # noqa: E402
from lstp_jax.cli import parse  # noqa: E402
from lstp_jax.env import NavEnv  # noqa: E402
from lstp_jax.wrappers import NavGymEnv, NavParallelEnv, NavVectorEnv, make_config  # noqa: E402


def _median_rate(run, work, repeats):
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        run()
        rates.append(work / (time.perf_counter() - t0))
    return statistics.median(rates)


def bench_vector(config: str, E: int, steps: int, repeats: int, rng) -> dict:
    envs = NavVectorEnv(config, num_envs=E)
    envs.reset(seed=0)
    acts = rng.uniform(-1, 1, (steps, E, 2)).astype(np.float32)
    t0 = time.perf_counter()
    for a in acts[:30]:
        envs.step(a)
    warm = time.perf_counter() - t0
    ends = [0]

    def run():
        for a in acts:
            _, _, term, trunc, _ = envs.step(a)
            ends[0] += int(term.sum() + trunc.sum())

    wrapped = _median_rate(run, E * steps, repeats)
    # the same jitted step on device arrays, no numpy round trip
    env = NavEnv(envs.config)
    step = jax.jit(env.batch_step_command, donate_argnums=(1,))
    state, _ = jax.jit(lambda k: env.batch_reset(k, E))(jax.random.PRNGKey(0))  # jit: no shared buffers
    cfg = envs.config.robot
    cmds = jnp.asarray(np.stack([cfg.v_max * (acts[..., 0] + 1) / 2, cfg.w_max * acts[..., 1]], -1)[:, :, None, :])
    keys = jax.random.split(jax.random.PRNGKey(1), steps)
    holder = [state]
    out = step(keys[0], holder[0], cmds[0])
    holder[0] = out[0]
    jax.block_until_ready(holder[0])

    def run_raw():
        s = holder[0]
        for i in range(steps):
            s = step(keys[i], s, cmds[i])[0]
        jax.block_until_ready(s)
        holder[0] = s

    raw = _median_rate(run_raw, E * steps, repeats)
    return {"what": f"NavVectorEnv E={E}", "envs": E, "steps_per_s": wrapped, "raw_steps_per_s": raw,
            "wrapper_share": wrapped / raw, "ms_per_step": 1e3 * E / wrapped, "episode_ends": ends[0],
            "warmup_s": warm}


def bench_single(config: str, steps: int, repeats: int, rng) -> dict:
    env = NavGymEnv(config)
    env.reset(seed=0)
    acts = rng.uniform(-1, 1, (steps, 2)).astype(np.float32)
    for a in acts[:10]:
        env.step(a)

    def run():
        for a in acts:
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                env.reset()

    r = _median_rate(run, steps, repeats)
    return {"what": "NavGymEnv (1 robot)", "envs": 1, "steps_per_s": r, "ms_per_step": 1e3 / r}


def bench_parallel(steps: int, repeats: int, rng) -> dict:
    env = NavParallelEnv("multi-10")
    env.reset(seed=0)
    acts = rng.uniform(-1, 1, (steps, 10, 2)).astype(np.float32)
    env.step({a: acts[0, i] for i, a in enumerate(env.agents)})
    count = [0]

    def run():
        for t in range(steps):
            if not env.agents:
                env.reset()
            count[0] += len(env.agents)
            env.step({a: acts[t, env._index[a]] for a in env.agents})

    rates, calls = [], []
    for _ in range(repeats):
        count[0] = 0
        t0 = time.perf_counter()
        run()
        dt = time.perf_counter() - t0
        rates.append(count[0] / dt)
        calls.append(steps / dt)
    return {"what": "NavParallelEnv multi-10 (agent-steps)", "envs": 1, "steps_per_s": statistics.median(rates),
            "ms_per_step": 1e3 / statistics.median(calls)}


@dataclass(frozen=True)
class WrapperThroughputConfig:
    """``python benchmarks/wrapper_throughput.py``: every field is a flag."""

    config: str = "single-30"
    """environment preset of the wrappers"""
    envs: str = "1,16,64,256"
    """comma-separated batch sizes of NavVectorEnv"""
    steps: int = 300
    """steps per timed run"""
    repeats: int = 3
    """timed repeats"""
    no_single: bool = False
    """leave out the single-environment wrappers (NavGymEnv, NavParallelEnv)"""
    json: Optional[Path] = None
    """write the results as JSON here"""


def main(argv=None) -> int:
    args = parse(WrapperThroughputConfig, argv, prog="python benchmarks/wrapper_throughput.py",
                 description=__doc__.splitlines()[0])
    rng = np.random.default_rng(0)
    rows = [bench_vector(args.config, int(e), args.steps, args.repeats, rng) for e in args.envs.split(",")]
    if not args.no_single:
        rows.append(bench_single(args.config, args.steps, args.repeats, rng))
        rows.append(bench_parallel(args.steps, args.repeats, rng))
    cfg = make_config(args.config)
    print(f"Wrapper throughput, {args.config} (evaluation mode, dt {cfg.robot.dt:.4f} s), random actions, "
          f"{args.steps} steps x {args.repeats}; load {os.getloadavg()[0]:.2f}")
    print(markdown_table(rows, ["what", "steps_per_s", "raw_steps_per_s", "wrapper_share", "ms_per_step"],
                         ["", "env-steps/s", "jitted step alone", "share", "ms / call"]))
    if args.json:
        write_json(args.json, {"benchmark": "wrapper_throughput", "config": args.config, "rows": rows,
                               "machine": machine_info()})
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
