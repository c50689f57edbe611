"""Batch-1 decision rate of the deployment runtime (numpy) and of the jitted JAX policy, one thread.

    python benchmarks/runtime_hz.py [--seconds 1.0] [--policies lstp,gru,linear,cnn] [--json OUT]

For every policy type: random (initialised) parameters are exported with ``export_policy`` and
loaded with ``export.runtime.Policy``; one decision is ``act(frames (5,130), goal (2,), vel (2,))
-> (v, w)`` as floats. The JAX column times ``jax.jit(apply + command_from_action)`` on batch-1
numpy inputs including the host round trip (what a robot loop would pay). Rates: 1 / median
latency of individually timed calls (the uncontended rate, robust to time-slicing on a shared
machine) and the plain throughput (calls / wall time) beside it. Threads: OMP/OpenBLAS/MKL set
to 1 before numpy is imported and XLA's CPU client restricted to one intra-op thread.

FLOPs per decision are counted by ``Policy.flops_per_decision`` (2 per multiply-add of the
runtime's matrix products, 1 per elementwise op). The Raspberry Pi 3 estimate assumes an
effective 1-2 GFLOP/s for float32 numpy on its Cortex-A53 cores (OpenBLAS GEMV/GEMM on small
matrices, NEON, one core; the A53's theoretical peak is ~9.6 GFLOP/s per core at 1.2 GHz, but
batch-1 products are matrix-vector and bound by memory: the Pi 3 has a 512 KB L2, so LSTP-Net's
~4 MB of weights stream from LPDDR2 every decision, which at ~2 GB/s gives a second ceiling,
``weight bytes / 2 GB/s``). The implied rate is the lower of the FLOP and bandwidth estimates.
"""
from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "VECLIB_MAXIMUM_THREADS",
           "NUMEXPR_NUM_THREADS"):
    os.environ[_v] = "1"
os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                           " --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1").strip()
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import json  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Optional  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

PI3_GFLOPS = (1.0, 2.0)  # effective float32 numpy GFLOP/s on a Raspberry Pi 3 (assumption)
PI3_BANDWIDTH = 2.0e9  # bytes/s, effective LPDDR2 streaming bandwidth (assumption)


def _rate(fn, seconds: float) -> tuple[float, float]:
    """(1 / median latency, throughput) in calls per second, each call timed on its own for
    ``seconds``. On a shared machine the throughput includes time-slicing with other processes;
    most calls still run uninterrupted, so 1 / median latency is the uncontended rate."""
    for _ in range(20):
        fn()
    lat = []
    clock = time.perf_counter
    t_end = clock() + seconds
    t_start = clock()
    while True:
        t = clock()
        fn()
        t2 = clock()
        lat.append(t2 - t)
        if t2 > t_end:
            break
    return 1.0 / statistics.median(lat), len(lat) / (clock() - t_start)


def run(policies: list[str], seconds: float) -> list[dict]:
    import jax
    import jax.numpy as jnp

    from export import export_policy
    from export.runtime import Policy
    from lstp_jax.config import preset
    from lstp_jax.networks import command_from_action, init_params, make_network, param_count

    cfg = preset("single-30")
    rng = np.random.default_rng(0)
    frames = rng.uniform(0.3, 4.0, (5, 130)).astype(np.float32)
    goal = np.array([2.5, 0.4], np.float32)
    vel = np.array([0.4, -0.3], np.float32)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in policies:
            net = make_network(name)
            params = init_params(net, jax.random.key(0))
            pol = Policy.load(export_policy(name, params, cfg, Path(tmp) / name))
            hz_np, thr_np = _rate(lambda: pol.act(frames, goal, vel), seconds)

            vmax, wmax = cfg.robot.v_max, cfg.robot.w_max

            @jax.jit
            def decide(p, s, st):
                mean, _, _ = net.apply(p, s, st)
                v, w = command_from_action(mean[0], vmax, wmax)
                return jnp.stack([v, w])

            state = np.concatenate([goal, vel])[None]

            def jax_act():
                v, w = np.asarray(decide(params, frames[None], state))
                return float(v), float(w)

            jax_act()
            hz_jax, thr_jax = _rate(jax_act, seconds)
            # the two agree (sanity)
            vj, wj = jax_act()
            vn, wn = pol.act(frames, goal, vel)
            assert abs(vj - vn) < 1e-5 and abs(wj - wn) < 1e-5, (name, vj, vn, wj, wn)
            flops = pol.flops_per_decision()
            wbytes = pol.weight_bytes()
            pi = {f"{g:g}": min(g * 1e9 / flops, PI3_BANDWIDTH / wbytes) for g in PI3_GFLOPS}
            rows.append({"policy": name, "params": param_count(params), "numpy_hz": hz_np,
                         "numpy_hz_throughput": thr_np, "jax_jit_hz": hz_jax,
                         "jax_jit_hz_throughput": thr_jax,
                         "flops_per_decision": flops, "weight_bytes": wbytes, "pi3_hz": pi})
    return rows


def table(rows: list[dict]) -> str:
    g = [f"{x:g}" for x in PI3_GFLOPS]
    out = ["| policy | params | numpy Hz | (throughput) | JAX jit Hz | (throughput) | MFLOP/decision | weights MB | "
           f"Pi 3 Hz (est., {g[0]}-{g[1]} GFLOP/s) |",
           "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        out.append(f"| {r['policy']} | {r['params']:,} | {r['numpy_hz']:,.0f} | {r['numpy_hz_throughput']:,.0f} | "
                   f"{r['jax_jit_hz']:,.0f} | {r['jax_jit_hz_throughput']:,.0f} | "
                   f"{r['flops_per_decision'] / 1e6:.2f} | {r['weight_bytes'] / 1e6:.2f} | "
                   f"{r['pi3_hz'][g[0]]:,.0f}-{r['pi3_hz'][g[1]]:,.0f} |")
    return "\n".join(out)


@dataclass(frozen=True)
class RuntimeHzConfig:
    """``python benchmarks/runtime_hz.py``: every field is a flag."""

    policies: str = "lstp,gru,linear,cnn"
    """comma list of shipped checkpoints to time"""
    seconds: float = 1.0
    """timing per policy and backend"""
    json: Optional[Path] = None
    """write the results as JSON here"""


def main(argv: list[str] | None = None) -> int:
    from lstp_jax.cli import parse
    args = parse(RuntimeHzConfig, argv, prog="python benchmarks/runtime_hz.py", description=__doc__.splitlines()[0])
    import jax

    rows = run([p.strip() for p in args.policies.split(",") if p.strip()], args.seconds)
    print(table(rows))
    print(f"\nbatch 1, one thread; {platform.machine()}, {os.cpu_count()} cpus, load average "
          f"{os.getloadavg()[0]:.1f}; numpy {np.__version__}, jax {jax.__version__}; "
          f"Pi 3 estimate = min(GFLOP/s / FLOPs, {PI3_BANDWIDTH / 1e9:g} GB/s / weight bytes)")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({
            "benchmark": "runtime_hz", "batch": 1, "threads": 1, "numpy": np.__version__,
            "jax": jax.__version__, "machine": platform.machine(), "cpu_count": os.cpu_count(),
            "load_average_1min": os.getloadavg()[0],
            "pi3_assumption": {"gflops": list(PI3_GFLOPS), "bandwidth_bytes_per_s": PI3_BANDWIDTH},
            "rows": rows}, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
