"""What the floor asks of each matmul: the dense products of one PPO minibatch pass (forward +
backward, the pass ``benchmarks/minibatch_profile.py`` profiles) timed one by one at their own
shapes, against the square 1024 x 1024 product whose rate defines the float32 floor of
``benchmarks/train_throughput.py``.

    python benchmarks/matmul_shapes.py [--policy lstp] [--minibatch 512] [--blocks 7] [--json OUT]

Every ``dot_general`` of the pass's jaxpr (inside scans times their length, inside custom
gradients as traced) is collected with its operand shapes; each distinct product is compiled
alone and timed as the best of ``--blocks`` blocks of repeats (the best: the host's speed drifts,
and a slowed block would flatter the shapes), and so is the square reference, before and after.
The table gives each shape's count, GFLOP and rate as a share of the reference. Two sums follow:
the pass's matmul FLOPs at the reference rate (the floor's time) and at each shape's own rate (the
time no schedule of these products can beat on this CPU), beside the whole pass's best wall
time. Where the second is far above the first, the floor is out of reach at these shapes, whatever
the code around the products does.
"""
from __future__ import annotations

import collections
import dataclasses
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import best_seconds, machine_info, markdown_table, write_json  # noqa: E402
from benchmarks.minibatch_profile import loss_grad  # noqa: E402
from benchmarks.train_throughput import matmul_rate  # noqa: E402
from lstp_jax.cli import parse  # noqa: E402
from lstp_jax.networks import POLICIES, make_network  # noqa: E402


@dataclass(frozen=True)
class MatmulShapesConfig:
    """``python benchmarks/matmul_shapes.py``."""

    policy: str = "lstp"
    """the network (lstp_jax.networks.POLICIES)"""
    minibatch: int = 512
    """samples per minibatch (SPEC §8: 16 x 256 / 8 = 512)"""
    blocks: int = 7
    """timed blocks per product; the best counts"""
    block_s: float = 0.05
    """about how long one block runs (its repeats are chosen from a first timing)"""
    json: Optional[str] = None
    """write the table and sums as JSON here"""


def _sub_jaxprs(eqn):
    """(jaxpr, multiplicity) of each sub-program of one equation (a scan's body counts its length)."""
    mult = int(eqn.params.get("length", 1)) if eqn.primitive.name == "scan" else 1
    for v in eqn.params.values():
        for item in (v if isinstance(v, (tuple, list)) else (v,)):
            if hasattr(item, "eqns"):
                yield item, mult
            elif hasattr(item, "jaxpr") and hasattr(item.jaxpr, "eqns"):
                yield item.jaxpr, mult


def dot_generals(jaxpr, mult: int = 1, out: Optional[collections.Counter] = None) -> collections.Counter:
    """Counter of (lhs shape, rhs shape, dimension numbers, lhs dtype, rhs dtype) over every
    ``dot_general`` of ``jaxpr`` and its sub-programs."""
    out = collections.Counter() if out is None else out
    for e in jaxpr.eqns:
        if e.primitive.name == "dot_general":
            lhs, rhs = (v.aval for v in e.invars[:2])
            dn = e.params["dimension_numbers"]
            dn = tuple(tuple(tuple(int(i) for i in x) for x in pair) for pair in dn)
            out[(tuple(lhs.shape), tuple(rhs.shape), dn, str(lhs.dtype), str(rhs.dtype))] += mult
        for sub, m in _sub_jaxprs(e):
            dot_generals(sub, mult * m, out)
    return out


def dot_flops(lhs: tuple, rhs: tuple, dn) -> float:
    """Multiply-adds x 2 of one dot_general: batch x lhs free x rhs free x contracted."""
    (lc, rc), (lb, rb) = dn
    batch = math.prod(lhs[i] for i in lb)
    contract = math.prod(lhs[i] for i in lc)
    lfree = math.prod(d for i, d in enumerate(lhs) if i not in lc and i not in lb)
    rfree = math.prod(d for i, d in enumerate(rhs) if i not in rc and i not in rb)
    return 2.0 * batch * contract * lfree * rfree


def main(argv: list[str] | None = None) -> int:
    a = parse(MatmulShapesConfig, argv, prog="python benchmarks/matmul_shapes.py", description=__doc__)
    if a.policy not in POLICIES:
        raise SystemExit(f"error: --policy {a.policy!r}; allowed: {', '.join(POLICIES)}")
    if a.minibatch < 1 or a.blocks < 1 or not a.block_s > 0:
        raise SystemExit("error: --minibatch and --blocks must be >= 1 and --block-s > 0")
    f, args = loss_grad(make_network, a.policy, "float32", a.minibatch)
    counts = dot_generals(jax.make_jaxpr(f)(*args).jaxpr)
    if not counts:
        raise SystemExit("error: the pass has no dot_general to time")
    ref_before = matmul_rate(blocks=a.blocks)
    pass_s = best_seconds(f, args, a.blocks, max(a.block_s, 0.5))
    rng = np.random.default_rng(0)
    rows = []
    for (lhs, rhs, dn, ldt, rdt), n in sorted(counts.items(), key=lambda kv: -dot_flops(*kv[0][:3]) * kv[1]):
        x = jnp.asarray(rng.standard_normal(lhs), ldt)
        y = jnp.asarray(rng.standard_normal(rhs), rdt)
        fn = jax.jit(lambda p, q, dn=dn: jax.lax.dot_general(p, q, dn))
        s = best_seconds(fn, (x, y), a.blocks, a.block_s)
        fl = dot_flops(lhs, rhs, dn)
        rows.append({"lhs": list(lhs), "rhs": list(rhs), "contract": [list(dn[0][0]), list(dn[0][1])],
                     "batch": [list(dn[1][0]), list(dn[1][1])], "count": n, "gflop_each": fl / 1e9,
                     "ms_each": 1e3 * s, "gflops_per_s": fl / s / 1e9})
    ref_after = matmul_rate(blocks=a.blocks)
    ref = max(ref_before, ref_after)
    total_fl = sum(r["count"] * r["gflop_each"] * 1e9 for r in rows)
    alone_s = sum(r["count"] * r["ms_each"] / 1e3 for r in rows)
    floor_s = total_fl / ref
    for r in rows:
        r["of_reference"] = r["gflops_per_s"] * 1e9 / ref
    print(f"{machine_info()['cpu']}; {a.policy}, minibatch {a.minibatch}, float32; the 1024^3 reference "
          f"{ref / 1e9:.0f} GFLOP/s (best of {a.blocks} blocks before {ref_before / 1e9:.0f}, after {ref_after / 1e9:.0f})\n")
    table = [{"operands": " x ".join(map(str, r["lhs"])) + " . " + " x ".join(map(str, r["rhs"])),
              "contracted": f"{r['contract'][0]}/{r['contract'][1]}", "count": r["count"],
              "gflop": f"{r['gflop_each'] * r['count']:.2f}", "ms": f"{r['ms_each'] * r['count']:.2f}",
              "rate": f"{r['gflops_per_s']:.0f}", "share": f"{100 * r['of_reference']:.0f} %"} for r in rows]
    print(markdown_table(table, headers=["operands", "contracted dims", "count", "GFLOP (all)", "ms alone (all)",
                                         "GFLOP/s", "of reference"]))
    print(f"\nthe pass: {total_fl / 1e9:.2f} GFLOP in its {sum(r['count'] for r in rows)} products; best wall time "
          f"{1e3 * pass_s:.1f} ms")
    print(f"its products at the reference rate (the floor): {1e3 * floor_s:.1f} ms; each at its own shape's "
          f"best rate: {1e3 * alone_s:.1f} ms ({100 * floor_s / alone_s:.0f} % of the reference rate on the FLOP "
          f"mean)")
    print(f"the pass at {100 * floor_s / pass_s:.0f} % of the floor and at {100 * alone_s / pass_s:.0f} % of its "
          f"products' own time")
    if a.json:
        write_json(a.json, {"config": dataclasses.asdict(a), "machine": machine_info(),
                            "reference_flops_per_s": ref, "reference_before": ref_before,
                            "reference_after": ref_after, "pass_s": pass_s, "products_floor_s": floor_s,
                            "products_alone_s": alone_s, "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
