"""Evaluation throughput: agent-steps per second of NH-ORCA and of LSTP-Net on the Table I / II settings.

    python benchmarks/eval_throughput.py [--policies orca,lstp] [--protocols table1,table2]
        [--batch-agents 256] [--chunk 50] [--rounds 3] [--json OUT]

What is timed is exactly what ``lstp_jax.evaluate`` runs: one jitted chunk of ``chunk`` control
steps (policy / NH-ORCA + ``NavEnv.step_command``, vmapped over ``batch_agents // agents``
episodes, evaluation mode, the protocol's world) from freshly reset episodes, so (nearly) all
agents are active. LSTP-Net runs with random-init parameters at the SPEC size (hidden 256,
1.35 M parameters), deterministic actions. The rate is the median over ``rounds`` chunks after
a warm-up chunk; the compile time of the chunk is reported too. Host checks between chunks of a
real evaluation add little (one small transfer per chunk).
"""
from __future__ import annotations

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import dataclasses  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Optional  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from benchmarks.common import machine_info  # noqa: E402
from lstp_jax import evaluate as ev  # noqa: E402
from lstp_jax.cli import parse, write_json  # noqa: E402
from lstp_jax.policies import PolicySpec, resolve_policy  # noqa: E402
from lstp_jax.protocols import episode_keys, eval_config, sample_scenes  # noqa: E402


def machine() -> str:
    return json.dumps(machine_info(), sort_keys=True, default=str)


def policy_spec(name: str) -> PolicySpec:
    if name == "orca":
        return resolve_policy("orca")
    from lstp_jax.networks import init_params, make_network, network_kwargs
    from lstp_jax.config import preset
    net = make_network(name, **network_kwargs(preset("single-30")))
    params = init_params(net, jax.random.PRNGKey(0))
    label = {"lstp": "LSTP-Net", "gru": "GRU policy", "linear": "Linear policy", "cnn": "CNN policy"}[name]
    return PolicySpec(label=f"{label} (random init)", kind=name, params=params, net=net)


def bench(spec: PolicySpec, protocol: str, batch_agents: int, chunk: int, rounds: int) -> dict:
    cfg = eval_config(protocol, spec.config)
    a = cfg.world.num_agents
    e = max(1, batch_agents // a)
    keys = episode_keys(0, range(e))
    scenes, _ = sample_scenes(cfg, keys)
    runner = ev._runner(spec, cfg, False, chunk)
    state0, obs0 = runner.reset(keys, scenes)
    z = jnp.zeros((e, a), bool)
    params = jax.device_put(spec.params) if spec.params is not None else None
    t = time.perf_counter()
    out = runner.run_chunk(params, state0, obs0, keys, z, z)
    jax.block_until_ready(out)
    compile_s = time.perf_counter() - t
    rates, active = [], []
    for _ in range(rounds):
        t = time.perf_counter()
        out = runner.run_chunk(params, state0, obs0, keys, z, z)
        jax.block_until_ready(out)
        dt = time.perf_counter() - t
        rates.append(e * a * chunk / dt)
        active.append(float(jnp.mean(out[2].astype(jnp.float32))))
    rate = statistics.median(rates)
    return {"policy": spec.label, "protocol": protocol, "episodes_in_batch": e, "agents": a,
            "batch_agents": e * a, "chunk": chunk, "agent_steps_per_s": rate,
            "ms_per_batch_step": 1e3 * e * a / rate, "active_fraction": statistics.mean(active),
            "compile_s": compile_s, "rates": rates,
            "est_1000_trials_s": None}


@dataclass(frozen=True)
class EvalThroughputConfig:
    """``python benchmarks/eval_throughput.py``: every field is a flag."""

    policies: str = "orca,lstp"
    """comma list of orca, lstp, gru, linear, cnn"""
    protocols: str = "table1,table2"
    """comma list of evaluation protocols"""
    batch_agents: int = 256
    """agents per evaluation batch"""
    chunk: int = 50
    """steps per jitted chunk"""
    rounds: int = 3
    """timed rounds (the median is reported)"""
    json: Optional[str] = None
    """write the results as JSON here"""


def main(argv=None) -> int:
    args = parse(EvalThroughputConfig, argv, prog="python benchmarks/eval_throughput.py",
                 description=__doc__.split("\n\n")[0])
    rows = []
    for p in args.policies.split(","):
        spec = policy_spec(p.strip())
        for proto in args.protocols.split(","):
            r = bench(spec, proto.strip(), args.batch_agents, args.chunk, args.rounds)
            # 1000 agent-trials at the paper's AS (~350-800 steps) and a few traps of 2500 steps
            r["est_1000_trials_s"] = 1000 * 600 / r["agent_steps_per_s"]
            rows.append(r)
            print(f"  {r['policy']} {r['protocol']}: {r['agent_steps_per_s']:.0f} agent-steps/s "
                  f"(compile {r['compile_s']:.1f} s)", file=sys.stderr, flush=True)
    m = machine()
    print(f"Evaluation throughput ({m}; {args.chunk}-step jitted chunks, median of {args.rounds})\n")
    print("| policy | protocol | agents in batch | agent-steps/s | ms per batch step | compile s | "
          "~s per 1000 trials |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['policy']} | {r['protocol']} | {r['episodes_in_batch']} x {r['agents']} | "
              f"{r['agent_steps_per_s']:.0f} | {r['ms_per_batch_step']:.1f} | {r['compile_s']:.1f} | "
              f"{r['est_1000_trials_s']:.0f} |")
    print("\n~s per 1000 trials assumes 600 steps per trial on average (no early-finish savings).")
    if args.json:
        write_json(args.json, {"machine": m, "args": dataclasses.asdict(args), "results": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
