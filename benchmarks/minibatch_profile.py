"""Where one PPO update's time goes. First the rollout's two parts apart: the simulator alone
(``--rollout-envs`` x ``--rollout-len`` batched steps, random actions) and the network's forward
pass alone (``--rollout-len`` calls on ``--rollout-envs`` samples, the batch the rollout gives it).
Then the forward + backward pass of the PPO loss on one minibatch, split by network module, by
pass (forward / backward) and into matmuls and the rest.

    python benchmarks/minibatch_profile.py [--policy lstp] [--minibatch 512] [--repeats 10]
        [--rollout-envs 16] [--rollout-len 256] [--compute-dtype float32] [--baseline REV] [--json OUT]

The update of SPEC §8 is 3 epochs x 8 minibatches of this pass (512 samples each at 16
environments x 256 steps), so this is what ``benchmarks/train_throughput.py``'s "update" column
is made of. The pass is traced with ``jax.profiler`` (XLA:CPU records one event per executed
thunk); each thunk is mapped to its HLO instruction's ``op_name`` (the Flax module path, and
``transpose(jvp(...))`` for the backward pass); a thunk that runs a dot (XLA's ``dot`` or a
YNNPACK/oneDNN matmul fusion) counts as "matmul", any other as "other" (elementwise fusions,
copies, concatenations, reductions). Rates are XLA's FLOP count of the whole pass over its
median wall time, against the measured 1024 x 1024 float32 matmul rate of this machine. The traced
thunk times add up the two cores' threads and carry the tracer's own cost, so they exceed the
wall time: read the module table as shares.

``--baseline REV`` profiles the networks of git revision REV as well, in the same process,
alternating with the current code, and adds the ratio.
"""
from __future__ import annotations

import collections
import dataclasses
import glob
import gzip
import json
import re
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Optional

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import machine_info, markdown_table, timeit, write_json  # noqa: E402
from benchmarks.train_throughput import flops, matmul_rate, networks_at  # noqa: E402
from lstp_jax.cli import parse  # noqa: E402
from lstp_jax.config import preset  # noqa: E402
from lstp_jax.networks import POLICIES, make_network, network_kwargs  # noqa: E402
from lstp_jax.ppo import PPOConfig, Transition, ppo_loss  # noqa: E402


@dataclass(frozen=True)
class MinibatchProfileConfig:
    """``python benchmarks/minibatch_profile.py``."""

    policy: str = "lstp"
    """the network (lstp_jax.networks.POLICIES)"""
    minibatch: int = 512
    """samples per minibatch (SPEC §8: 16 x 256 / 8 = 512)"""
    repeats: int = 10
    """timed passes per code version (the median is reported); the trace covers as many"""
    compute_dtype: Literal["float32", "bfloat16"] = "float32"
    """the matmul dtype (float32: the exact path)"""
    rollout_envs: int = 16
    """environments of the rollout part (SPEC §8: 16; 0 skips it)"""
    rollout_len: int = 256
    """steps of the rollout part (SPEC §8: 256)"""
    baseline: Optional[str] = None
    """also profile lstp_jax/networks.py at this git revision, in the same process"""
    json: Optional[str] = None
    """also write the rows and the machine as JSON here"""


def loss_grad(build, policy: str, compute_dtype: str, n: int):
    """(jitted gradient of the PPO loss on a fixed random minibatch of n samples, its params)."""
    cfg = preset("single-30")
    net = build(policy, compute_dtype=compute_dtype, **network_kwargs(cfg))
    k = jax.random.split(jax.random.PRNGKey(0), 6)
    scans = jax.random.uniform(k[0], (n, cfg.lidar.frames, cfg.lidar.beam_count)) * cfg.lidar.max_range
    state = jax.random.normal(k[1], (n, 4))
    params = net.init(k[2], scans[:1], state[:1])
    batch = Transition(scans=scans, state=state, action=jax.random.normal(k[3], (n, 2)), logp=jnp.zeros(n) - 2.0,
                       value=jnp.zeros(n), reward=jnp.zeros(n), done=jnp.zeros(n, bool))
    adv, ret = jax.random.normal(k[4], (n,)), jax.random.normal(k[5], (n,))

    def grad(p, b, a, r):
        return jax.grad(lambda q: ppo_loss(q, net.apply, b, a, r, PPOConfig())[0])(p)

    return jax.jit(grad), (params, batch, adv, ret)


def rollout_parts(policy: str, envs: int, steps: int, repeats: int) -> dict:
    """Seconds of ``steps`` batched simulator steps of ``envs`` single-30 scenes (random actions;
    observations and rewards consumed) and of ``steps`` network forward calls on ``envs`` samples,
    each in one jitted ``lax.scan``; with the FLOP rate of the forward calls."""
    from lstp_jax.env import NavEnv
    from lstp_jax.ppo import flat_inputs
    cfg = preset("single-30")
    env = NavEnv(cfg)
    net = make_network(policy, **network_kwargs(cfg))
    state, obs = env.batch_reset(jax.random.PRNGKey(0), envs)
    params = net.init(jax.random.PRNGKey(1), *flat_inputs(obs))
    key = jax.random.PRNGKey(2)

    @jax.jit
    def sim(state, obs, key):
        def step(c, k):
            s, o = c
            s, o, r, _, _ = env.batch_step(k, s, jax.random.normal(k, (envs, env.num_agents, 2)))
            return (s, o), r.sum() + o.scans.sum()
        return jax.lax.scan(step, (state, obs), jax.random.split(key, steps))[1].sum()

    @jax.jit
    def forward(params, obs, key):
        scans, st = flat_inputs(obs)
        def step(c, _):  # each call's input depends on the last one's output: no call is hoisted
            mean, _, value = net.apply(params, scans + c, st)
            return c + 1e-6 * mean.sum(), value.sum()
        return jax.lax.scan(step, jnp.float32(0), None, length=steps)[1].sum()

    s_sim = timeit(lambda: sim(state, obs, key), repeats)["wall_s"]
    s_net = timeit(lambda: forward(params, obs, key), repeats)["wall_s"]
    scans, st = flat_inputs(obs)
    fl = flops(lambda p: net.apply(p, scans, st), params) * steps
    return {"envs": envs, "steps": steps, "simulator_s": s_sim, "network_forward_s": s_net,
            "network_forward_gflops_per_s": fl / s_net / 1e9}


def _op_names(hlo_text: str) -> dict[str, str]:
    """HLO instruction name -> its op_name metadata (compiled module text)."""
    out = {}
    for line in hlo_text.splitlines():
        m = re.match(r"\s*(?:ROOT\s+)?%?([\w.\-]+) = .*?op_name=\"([^\"]*)\"", line)
        if m:
            out[m.group(1)] = m.group(2)
    return out


def _category(name: str, op_name: str | None, modules: set) -> tuple[str, str, str]:
    """(pass, module, kind) of one thunk; a module outside ``modules`` (the network's top-level
    parameter names) is "(loss and glue)"."""
    kind = "matmul" if (name.startswith(("dot", "ynn_fusion", "onednn", "custom-call")) or ".dot" in name) else "other"
    if op_name is None:
        return "?", "(loss and glue)", kind
    parts = [p for p in op_name.split("/") if not p.startswith("jit(")]
    backward = any(p.startswith("transpose(") for p in parts)
    inner = [p for p in parts if not p.startswith(("transpose(", "jvp("))]
    module = next((p for p in inner if p in modules), "(loss and glue)")
    return ("backward" if backward else "forward"), module, kind


def profile(f, args, repeats: int) -> dict:
    """Per (pass, module, kind): ms per pass, from a jax.profiler trace of ``repeats`` passes."""
    jax.block_until_ready(f(*args))
    names = _op_names(f.lower(*args).compile().as_text())
    modules = set(args[0]["params"])
    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d, create_perfetto_trace=True):
            for _ in range(repeats):
                jax.block_until_ready(f(*args))
        files = sorted(glob.glob(f"{d}/**/perfetto_trace.json.gz", recursive=True))
        if not files:
            return {}
        with gzip.open(files[-1]) as fh:
            trace = json.load(fh)
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    agg: collections.Counter = collections.Counter()
    for e in events:
        name = e.get("name", "")
        if e.get("ph") != "X" or name.startswith("$") or "Thunk" in name or "ThreadPool" in name or " " in name:
            continue
        if name not in names and not re.match(r"^[\w.\-]+$", name):
            continue
        agg[_category(name, names.get(name), modules)] += e.get("dur", 0) / 1e3 / repeats
    return dict(agg)


def main(argv: list[str] | None = None) -> int:
    a = parse(MinibatchProfileConfig, argv, prog="python benchmarks/minibatch_profile.py", description=__doc__)
    if a.policy not in POLICIES:
        raise SystemExit(f"error: --policy {a.policy!r}; allowed: {', '.join(POLICIES)}")
    if a.minibatch < 1 or a.repeats < 1 or a.rollout_envs < 0 or a.rollout_len < 1:
        raise SystemExit("error: --minibatch, --repeats and --rollout-len must be >= 1, --rollout-envs >= 0")
    rate = matmul_rate()
    roll = rollout_parts(a.policy, a.rollout_envs, a.rollout_len, max(3, a.repeats // 3)) if a.rollout_envs else None
    if roll:
        print(f"rollout parts ({a.rollout_envs} single-30 scenes x {a.rollout_len} steps): simulator alone "
              f"{roll['simulator_s']:.3f} s; network forward alone {roll['network_forward_s']:.3f} s "
              f"({a.rollout_len} calls of {a.rollout_envs}, {roll['network_forward_gflops_per_s']:.0f} GFLOP/s)\n")
    codes = [("now", make_network)]
    if a.baseline:
        codes.append((a.baseline, networks_at(a.baseline).make_network))
    built = {c: loss_grad(b, a.policy, a.compute_dtype, a.minibatch) for c, b in codes}
    ms = {c: [] for c, _ in codes}
    for _ in range(3):  # alternate the versions: the host's speed drifts
        for c, _ in codes:
            f, args = built[c]
            ms[c].append(1e3 * timeit(lambda: f(*args), max(1, a.repeats // 3))["wall_s"])
    results = {}
    for c, _ in codes:
        f, args = built[c]
        gflop = flops(f, *args) / 1e9
        wall = float(np.median(ms[c]))
        results[c] = {"wall_ms": wall, "gflop": gflop, "gflops_per_s": gflop / wall * 1e3,
                      "of_matmul_rate": gflop / wall * 1e12 / rate, "profile": profile(f, args, a.repeats)}
    print(f"{a.policy}, minibatch {a.minibatch}, {a.compute_dtype}: forward + backward of the PPO loss; "
          f"measured 1024^3 float32 matmul rate {rate / 1e9:.0f} GFLOP/s\n")
    rows = []
    for c, r in results.items():
        row = {"code": c, "ms per pass": r["wall_ms"], "GFLOP": r["gflop"], "GFLOP/s": r["gflops_per_s"],
               "of matmul rate": f"{100 * r['of_matmul_rate']:.0f} %"}
        if a.baseline:
            row["now's speed x"] = f"{r['wall_ms'] / results['now']['wall_ms']:.2f}"
        rows.append(row)
    print(markdown_table(rows))
    for c, r in results.items():
        prof = r["profile"]
        if not prof:
            print(f"\n{c}: no profiler trace was written (this jax version); the totals above stand")
            continue
        by_mod: dict = collections.defaultdict(collections.Counter)
        for (ps, mod, kind), v in prof.items():
            by_mod[(mod, ps)][kind] += v
        total = sum(prof.values())
        mm = sum(v for k, v in prof.items() if k[2] == "matmul")
        print(f"\n{c}: the traced thunks take {total:.1f} ms per pass (matmul {mm:.1f}, other {total - mm:.1f})\n")
        body = [{"module": mod, "pass": ps, "matmul ms": cnt["matmul"], "other ms": cnt["other"],
                 "share": f"{100 * (cnt['matmul'] + cnt['other']) / total:.0f} %"}
                for (mod, ps), cnt in sorted(by_mod.items(), key=lambda kv: -sum(kv[1].values()))]
        print(markdown_table(body))
    if a.json:
        out = {"config": dataclasses.asdict(a), "matmul_gflops": rate / 1e9, "machine": machine_info(), "rollout": roll,
               "results": {c: {k: v for k, v in r.items() if k != "profile"} | {
                   "profile": [{"pass": k[0], "module": k[1], "kind": k[2], "ms": v} for k, v in r["profile"].items()]}
                   for c, r in results.items()}}
        write_json(a.json, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
