"""How a policy fails: its collisions by kind, speed, bearing and time, and its outcomes by how
far the shortest collision-free path detours from the straight line.

    python scripts/failure_anatomy.py EVAL.json [EVAL.json ...] [--plan docs/feasibility_table1.json]

``EVAL.json``: a file written by ``python -m lstp_jax.evaluate ... --json`` (its per-trial
``records`` carry the outcome and, for a collision, what was hit, the robot's speed, the closing
speed and the bearing of the contact). ``--plan``: a file written by ``python -m
lstp_jax.feasibility --json`` on the same protocol and seed; each trial's detour ratio (planner path
/ straight distance; inf where no path exists) then splits the outcomes.

Prints two markdown tables per policy. A side swipe is a contact at a bearing beyond 45 degrees
from the heading; "fast" is above 0.8 of the robot's top speed (1 m/s unless the file says
otherwise).
"""
from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Optional

import numpy as np
import tyro

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lstp_jax.cli import parse  # noqa: E402

DETOUR_BINS = ((1.0, 1.15), (1.15, 1.6), (1.6, float("inf")))
"""Detour-ratio bins [lo, hi) for the outcome table; infeasible trials get their own row."""


def load_results(path: str | Path, records: bool = True) -> list[dict]:
    """The policy results of an evaluation JSON, each with its per-trial ``records`` (required
    unless ``records`` is False)."""
    p = Path(path)
    if not p.is_file():
        raise SystemExit(f"error: {str(p)!r} is not a file (an evaluation JSON from lstp_jax.evaluate --json)")
    try:
        d = json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise SystemExit(f"error: {str(p)!r} is not valid JSON ({e})")
    results = d.get("results") if isinstance(d, dict) else None
    if not isinstance(results, list) or not results:
        raise SystemExit(f"error: {str(p)!r} has no 'results' list (write it with lstp_jax.evaluate --json)")
    if records and any("records" not in r for r in results):
        raise SystemExit(f"error: {str(p)!r} has no per-trial records (write it with lstp_jax.evaluate --json)")
    return results


def partner_frozen(records: list[dict]) -> list[bool]:
    """For each robot-robot collision of ``records`` (in order), whether the robot hit had already
    ended its own trial (arrived or collided at an earlier step): in the evaluation it then stands
    where it stopped, a static disk (SPEC §6), which training never shows without --static-robots."""
    ended = {(r["episode"], r["agent"]): r["steps"] for r in records}
    return [ended.get((r["episode"], r["hit"]["index"]), 10 ** 9) < r["hit"]["step"] for r in records
            if r["outcome"] == "collision" and r.get("hit") and r["hit"]["kind"] == "robot"]


def collision_table(records: list[dict], v_max: float = 1.0) -> list[dict]:
    """One row per kind of thing hit: count, median speed, share fast, median closing speed,
    median |bearing| and share of side swipes, median time and share in the first 3 s; for robots
    also how many of the robots hit had stopped already (``partner_frozen``)."""
    hits = [r["hit"] for r in records if r["outcome"] == "collision" and r.get("hit")]
    frozen = sum(partner_frozen(records))
    rows = []
    for kind in sorted({h["kind"] for h in hits}):
        hh = [h for h in hits if h["kind"] == kind]
        sp = np.array([h["speed"] for h in hh], float)
        cs = np.array([h["closing_speed"] for h in hh], float)
        b = np.abs(np.array([h["bearing_deg"] for h in hh], float))
        t = np.array([h["time_s"] for h in hh], float)
        rows.append({"kind": kind, "n": len(hh), "speed_median": float(np.median(sp)),
                     "fast_share": float(np.mean(sp > 0.8 * v_max)), "closing_median": float(np.median(cs)),
                     "bearing_median": float(np.median(b)), "side_share": float(np.mean(b > 45.0)),
                     "time_median": float(np.median(t)), "early_share": float(np.mean(t < 3.0)),
                     "frozen": frozen if kind == "robot" else None})
    return rows


def detour_table(records: list[dict], plan_trials: list[dict]) -> list[dict]:
    """Outcome shares per detour-ratio bin (the planner's path over the straight distance)."""
    by_trial = {(r["episode"], r["agent"]): r["outcome"] for r in records}
    ratio, out = [], []
    for t in plan_trials:
        o = by_trial.get((t["episode"], t["agent"]))
        if o is None:
            continue
        ratio.append(np.inf if t["path_m"] is None else t["path_m"] / max(t["straight_m"], 1e-9))
        out.append(o)
    if not out:
        raise SystemExit("error: the plan and the evaluation share no trial (same protocol and --seed?)")
    ratio, out = np.array(ratio), np.array(out)
    rows = []
    bins = [(f"{lo:.2f}-{hi:.2f}" if np.isfinite(hi) else f">= {lo:.2f}", (ratio >= lo) & (ratio < hi) & np.isfinite(ratio))
            for lo, hi in DETOUR_BINS] + [("no path", ~np.isfinite(ratio))]
    for name, m in bins:
        n = int(m.sum())
        if n:
            rows.append({"detour": name, "n": n, **{k: float(100 * np.mean(out[m] == k))
                                                     for k in ("success", "collision", "trap")}})
    return rows


@dataclass(frozen=True)
class FailureAnatomyConfig:
    """``python scripts/failure_anatomy.py EVAL.json [...]``."""

    evals: Annotated[tuple[str, ...], tyro.conf.Positional]
    """evaluation JSONs (lstp_jax.evaluate --json)"""
    plan: Optional[str] = None
    """a feasibility JSON (lstp_jax.feasibility --json) of the same protocol and seed"""


def main(argv: list[str] | None = None) -> None:
    a = parse(FailureAnatomyConfig, argv, prog="python scripts/failure_anatomy.py", description=__doc__)
    plan = None
    if a.plan:
        p = json.loads(Path(a.plan).read_text()) if Path(a.plan).is_file() else None
        if p is None or "plan" not in p:
            raise SystemExit(f"error: --plan {a.plan!r} is not a feasibility JSON (lstp_jax.feasibility --json)")
        plan = p["plan"]
    for path in a.evals:
        for res in load_results(path):
            v_max = float(res.get("env_config", {}).get("robot", {}).get("v_max", 1.0))
            print(f"\n{res['policy']} on {res['protocol']} (seed {res['seed']}, {res['trials']} trials): "
                  f"SR {res['SR']:.1f} / CR {res['CR']:.1f} / TR {res['TR']:.1f} %\n")
            print("| hit | n | speed m/s (median) | fast | closing m/s | abs. bearing deg | side swipes | time s | "
                  "first 3 s | into a stopped robot |")
            print("|---|---|---|---|---|---|---|---|---|---|")
            for r in collision_table(res["records"], v_max):
                print(f"| {r['kind']} | {r['n']} | {r['speed_median']:.2f} | {100 * r['fast_share']:.0f} % | "
                      f"{r['closing_median']:.2f} | {r['bearing_median']:.0f} | {100 * r['side_share']:.0f} % | "
                      f"{r['time_median']:.1f} | {100 * r['early_share']:.0f} % | "
                      f"{'-' if r['frozen'] is None else r['frozen']} |")
            if plan is not None and (plan["protocol"], plan["seed"]) != (res["protocol"], res["seed"]):
                print(f"\n(--plan is for {plan['protocol']} seed {plan['seed']}: no detour table for this one)")
            elif plan is not None:
                print("\n| detour (planner path / straight) | trials | SR % | CR % | TR % |\n|---|---|---|---|---|")
                for r in detour_table(res["records"], plan["trials"]):
                    print(f"| {r['detour']} | {r['n']} | {r['success']:.1f} | {r['collision']:.1f} | {r['trap']:.1f} |")


if __name__ == "__main__":
    main()
