"""End-to-end PPO training throughput (rollout + update) for the four policies.

    python benchmarks/train_throughput.py [--policies lstp gru linear cnn] [--preset single-30]
        [--num-envs 16] [--rollout-len 256] [--updates 2] [--baseline REV] [--json OUT] [--quick]
        [--goal-progress distance_angle geodesic]

For each policy: compile time of one update, then the mean wall time of ``--updates`` updates,
split into the rollout (env + policy forward, measured alone) and the rest (GAE + 3 epochs x 8
minibatches of PPO). SPEC §8 settings by default (rollout 256, 3 epochs, 8 minibatches).

Each policy runs once per ``--compute-dtypes`` entry (float32, the exact path, and bfloat16,
the trainer's mixed-precision default) in the same process, with the ratio between them.
``--baseline REV`` also times the networks of git revision REV (``networks_at``) just before the
current code at each setting, and the ratio column becomes current / REV. ``--goal-progress``
times the goal term's measures side by side (``RewardConfig.progress``; ``geodesic`` adds the
distance fields' cost to the rollout), the ratio then against the first.

The *floor* column is what the network alone costs: XLA's FLOP count of one forward pass per
rollout sample plus one forward+backward pass per sample and epoch, divided by this machine's
measured dense float32 matmul rate: no float32 implementation of this PPO on this CPU can beat
it (bfloat16 matmuls run at a higher rate on CPUs with AMX / AVX512-BF16, so they can).
"""
from __future__ import annotations

import dataclasses
import json
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Optional


def _early_devices(argv: list[str]) -> int:
    """The largest ``--devices`` count asked for (read before jax is imported)."""
    if "--devices" not in argv:
        return 1
    vals = []
    for a in argv[argv.index("--devices") + 1:]:
        if a.startswith("--"):
            break
        vals.append(int(a))
    return max(vals or [1])


if _early_devices(sys.argv[1:]) > 1 and "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    # one XLA host device per core, so that --devices 2 can shard the env batch (data parallel)
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                               f" --xla_force_host_platform_device_count={os.cpu_count() or 1}").strip()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import best_seconds  # noqa: E402
from lstp_jax.cli import parse  # noqa: E402
from lstp_jax.config import preset  # noqa: E402
from lstp_jax.env import NavEnv  # noqa: E402
from lstp_jax.networks import make_network, network_kwargs, param_count  # noqa: E402
from lstp_jax.ppo import PPOConfig, Transition, make_train, ppo_loss, shard_runner  # noqa: E402


def matmul_rate(n: int = 1024, reps: int = 10, blocks: int = 5) -> float:
    """Measured dense float32 matmul FLOP/s (n x n): the best of ``blocks`` timings of ``reps``
    products. The best, not the mean: a block that another process or the host slowed would
    lower the floor and flatter every "of floor" figure (one block of 10 read 84 to 120 GFLOP/s
    on the same idle host within minutes, session 31)."""
    a = jnp.ones((n, n), jnp.float32)
    return 2 * n ** 3 / best_seconds(jax.jit(lambda x: x @ x), (a,), blocks, reps=reps)


def flops(fn, *args) -> float:
    ca = jax.jit(fn).lower(*args).compile().cost_analysis()
    ca = ca[0] if isinstance(ca, (list, tuple)) else ca
    return float(ca.get("flops", float("nan")))


def network_flops(net, params, batch: int = 256) -> tuple[float, float]:
    """(forward, forward+backward of the PPO loss) FLOPs per sample."""
    scans = jnp.zeros((batch, 5, 130))
    st = jnp.zeros((batch, 4))
    fwd = flops(lambda p, s, x: net.apply(p, s, x), params, scans, st) / batch
    tr = Transition(scans=scans, state=st, action=jnp.zeros((batch, 2)), logp=jnp.zeros(batch),
                    value=jnp.zeros(batch), reward=jnp.zeros(batch), done=jnp.zeros(batch, bool))
    grad = jax.grad(lambda p: ppo_loss(p, net.apply, tr, jnp.ones(batch), jnp.zeros(batch), PPOConfig())[0])
    bwd = flops(grad, params) / batch
    return fwd, bwd


def networks_at(rev: str):
    """``lstp_jax/networks.py`` as it was at git revision ``rev``, loaded as a module beside the
    current one (its relative imports resolve in the current package): the code before a change,
    timed in the same process as the code after it."""
    import importlib.util
    import subprocess
    root = Path(__file__).resolve().parents[1]
    try:
        src = subprocess.run(["git", "show", f"{rev}:lstp_jax/networks.py"], cwd=root, capture_output=True,
                             text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError) as e:
        raise SystemExit(f"error: --baseline {rev!r}: cannot read lstp_jax/networks.py there ({e})")
    name = f"lstp_jax._networks_at_{rev.replace('~', '_').replace('^', '_')}"
    mod = importlib.util.module_from_spec(importlib.util.spec_from_loader(name, loader=None))
    mod.__package__ = "lstp_jax"
    sys.modules[name] = mod  # dataclasses and flax look the module up by name
    exec(compile(src, f"{rev}:lstp_jax/networks.py", "exec"), mod.__dict__)
    return mod


def bench(policy: str, preset_name: str, num_envs: int, rollout_len: int, updates: int,
          compute_dtype: str = "float32", devices: int = 1, networks=None, code: str = "now",
          goal_progress: str = "distance_angle") -> dict:
    cfg = preset(preset_name)
    cfg = dataclasses.replace(cfg, reward=dataclasses.replace(cfg.reward, progress=goal_progress))
    env = NavEnv(cfg)
    build = networks.make_network if networks is not None else make_network
    net = build(policy, compute_dtype=compute_dtype, **network_kwargs(cfg))
    ppo = PPOConfig(rollout_len=rollout_len)
    tr = make_train(env, net, ppo, num_envs)
    runner = tr.init(jax.random.PRNGKey(0))
    if devices > 1:
        runner = shard_runner(runner, jax.devices()[:devices])
    samples = rollout_len * num_envs * env.num_agents
    t = time.perf_counter()
    runner, m = tr.update_chunk(runner, 1)
    jax.block_until_ready(m)
    first = time.perf_counter() - t
    t = time.perf_counter()
    for _ in range(updates):
        runner, m = tr.update_chunk(runner, 1)
    jax.block_until_ready(m)
    per_update = (time.perf_counter() - t) / updates
    r = tr.rollout_fn(runner)
    jax.block_until_ready(r)
    t = time.perf_counter()
    for _ in range(updates):
        r = tr.rollout_fn(runner)
    jax.block_until_ready(r)
    per_rollout = (time.perf_counter() - t) / updates
    fwd, bwd = network_flops(build(policy, **network_kwargs(cfg)), runner.params)  # float32 FLOPs
    return {
        "policy": policy, "code": code, "compute_dtype": compute_dtype, "devices": devices, "preset": preset_name,
        "goal_progress": goal_progress,
        "num_envs": num_envs, "rollout_len": rollout_len,
        "samples_per_update": samples, "params": param_count(runner.params),
        "compile_s": first - per_update, "update_s": per_update, "rollout_s": per_rollout,
        "learn_s": per_update - per_rollout, "agent_steps_per_s": samples / per_update,
        "fwd_flops_per_sample": fwd, "train_flops_per_sample": fwd + ppo.epochs * bwd,
        "bwd_flops_per_sample": bwd, "epochs": ppo.epochs,
    }


@dataclass(frozen=True)
class TrainThroughputConfig:
    """``python benchmarks/train_throughput.py``: every field is a flag."""

    policies: tuple[Literal["lstp", "gru", "linear", "cnn"], ...] = ("lstp", "gru", "linear", "cnn")
    """policies to time"""
    preset: str = "single-30"
    """environment preset"""
    num_envs: int = 16
    """environments in the rollout batch"""
    rollout_len: int = 256
    """rollout steps per update (SPEC: 256)"""
    updates: int = 2
    """timed updates (after one compiled)"""
    compute_dtypes: tuple[Literal["float32", "bfloat16"], ...] = ("float32", "bfloat16")
    """network matmul dtypes to time side by side (float32: the exact path of the code before mixed
    precision; bfloat16: the trainer's default)"""
    devices: tuple[int, ...] = (1,)
    """host-device counts to time side by side (>1: the env batch and the PPO minibatches sharded over
    XLA host devices, one per core, data parallel; the trainer's --devices)"""
    baseline: Optional[str] = None
    """also time the networks of this git revision (``lstp_jax/networks.py`` there; e.g. a commit
    before a change), interleaved with the current code in the same run: the ratio column is
    current / baseline"""
    json: Optional[str] = None
    """write the results as JSON here"""
    quick: bool = False
    """rollout 64, 1 timed update"""
    goal_progress: tuple[Literal["distance_angle", "distance", "geodesic"], ...] = ("distance_angle",)
    """goal-term measures to time side by side (``RewardConfig.progress``; the ratio column is then
    against the first)"""


def main(argv: list[str] | None = None) -> None:
    a = parse(TrainThroughputConfig, argv, prog="python benchmarks/train_throughput.py", description=__doc__)
    if a.quick:
        a = dataclasses.replace(a, rollout_len=64, updates=1)
    rate_before = matmul_rate()
    codes = [("now", None)] + (  # "now": the working tree, committed or not
        [(a.baseline, networks_at(a.baseline))] if a.baseline else [])
    # baseline and current one after the other for each setting, so that both see the same load
    rows = [bench(p, a.preset, a.num_envs, a.rollout_len, a.updates, dt, d, mod, code, gp)
            for p in a.policies for d in a.devices for dt in a.compute_dtypes for gp in a.goal_progress
            for code, mod in codes[::-1]]
    # the matmul rate again after the runs, and the floor on the faster of the two readings
    rate_after = matmul_rate()
    rate = max(rate_before, rate_after)
    for r in rows:
        r["floor_agent_steps_per_s"] = rate / r["train_flops_per_sample"]
        n = r["samples_per_update"]
        r["rollout_of_floor"] = n * r["fwd_flops_per_sample"] / rate / r["rollout_s"]
        r["learn_of_floor"] = n * r["epochs"] * r["bwd_flops_per_sample"] / rate / r["learn_s"]
    key = lambda r: (r["policy"], r["compute_dtype"], r["devices"], r["goal_progress"])  # noqa: E731
    if a.baseline:
        base = {key(r): r["agent_steps_per_s"] for r in rows if r["code"] == a.baseline}
        ref = lambda r: base[key(r)]  # noqa: E731
        ratio_head = f"x {a.baseline}"
    elif len(a.goal_progress) > 1:
        base = {key(r)[:3]: r["agent_steps_per_s"] for r in rows if r["goal_progress"] == a.goal_progress[0]}
        ref = lambda r: base[key(r)[:3]]  # noqa: E731
        ratio_head = f"x {a.goal_progress[0]}"
    else:
        base = {r["policy"]: r["agent_steps_per_s"] for r in rows
                if r["compute_dtype"] == a.compute_dtypes[0] and r["devices"] == a.devices[0]}
        ref = lambda r: base[r["policy"]]  # noqa: E731
        ratio_head = f"x {a.compute_dtypes[0]}, {a.devices[0]} device"
    for r in rows:
        r["speedup"] = r["agent_steps_per_s"] / ref(r)
        r["of_floor"] = r["agent_steps_per_s"] / r["floor_agent_steps_per_s"]
    print(f"\nmachine: {platform.machine()} {os.cpu_count()} cores, jax {jax.__version__} "
          f"{jax.default_backend()}, measured matmul {rate / 1e9:.0f} GFLOP/s (best of 5 blocks before the runs "
          f"{rate_before / 1e9:.0f}, after {rate_after / 1e9:.0f}); preset {a.preset}, "
          f"{a.num_envs} envs x {a.rollout_len} steps, 3 epochs x 8 minibatches\n")
    print("| policy | code | goal term | matmul dtype | devices | params | compile s | rollout s | update (GAE+SGD) s | "
          f"agent-steps/s | {ratio_head} | float32 floor agent-steps/s | of floor | train MFLOP/sample |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['policy']} | {r['code']} | {r['goal_progress']} | {r['compute_dtype']} | {r['devices']} | {r['params']:,} | "
              f"{r['compile_s']:.1f} | "
              f"{r['rollout_s']:.2f} | "
              f"{r['learn_s']:.2f} | {r['agent_steps_per_s']:,.0f} | {r['speedup']:.2f} | "
              f"{r['floor_agent_steps_per_s']:,.0f} | {100 * r['of_floor']:.0f} % | {r['train_flops_per_sample'] / 1e6:.1f} |")
    print()
    for r in rows:
        print(f"* {r['policy']} ({r['code']}, {r['compute_dtype']}, {r['devices']} device(s), {r['goal_progress']}): "
              f"the rollout at {100 * r['rollout_of_floor']:.0f} % of its floor (one forward pass per sample), "
              f"GAE + the minibatches at {100 * r['learn_of_floor']:.0f} % of theirs (forward + backward per "
              f"sample and epoch)")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"matmul_flops_per_s": rate, "matmul_flops_per_s_before": rate_before,
                       "matmul_flops_per_s_after": rate_after, "rows": rows}, f, indent=2)


if __name__ == "__main__":
    main()
