"""What a policy does in the trials it does not finish (traps: the time ran out): does it park,
and where?

    python scripts/trap_anatomy.py RUN [RUN ...] [--protocol table1] [--episodes 300] [--seed 0] [--max-steps N] [--json OUT]

Runs each policy on the protocol's scenes (deterministic actions, as ``lstp_jax.evaluate``) with
its paths recorded, and sorts every trapped agent-trial by how it ended:

- **parked**: it moved less than ``--still-m`` in the last ``--still-s`` seconds;
- **at the edge**: its final position is outside the arena or within ``--edge-m`` of its border
  (the obstacle region; the spec's worlds have no walls, so beyond it lies open floor);
- and the final clearance to the nearest obstacle, the path length and the goal distance at the
  start and at the end.

Prints one markdown table (one row per policy); ``--json`` also writes every trapped trial.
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


def path_length(path: np.ndarray) -> float:
    """Metres along a path (T, 2) of positions; 0 for a single position."""
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())


def trap_facts(path: np.ndarray, goal: np.ndarray, arena: tuple[float, float], dt: float,
               still_s: float = 4.0, still_m: float = 0.1, edge_m: float = 0.5) -> dict:
    """How one agent-trial ended, from its path (T+1, 2) (one position per control step)."""
    path = np.asarray(path, float)
    n = max(1, int(round(still_s / dt)))
    moved_tail = path_length(path[-(n + 1):])
    half = np.asarray(arena, float) / 2.0
    edge = float(np.max(np.abs(path[-1]) - half))  # > 0: outside the arena
    return {"parked": moved_tail < still_m, "at_edge": edge > -edge_m, "outside": edge > 0.0,
            "moved_last_m": moved_tail,
            "path_m": path_length(path),
            "goal_start_m": float(np.linalg.norm(path[0] - goal)), "goal_end_m": float(np.linalg.norm(path[-1] - goal))}


@dataclass(frozen=True)
class TrapAnatomyConfig:
    """``python scripts/trap_anatomy.py RUN [...]``."""

    runs: Annotated[tuple[str, ...], tyro.conf.Positional]
    """policies: run folders or checkpoint folders"""
    protocol: str = "table1"
    """the evaluation protocol (lstp_jax.protocols; every agent of a multi-robot one is counted)"""
    episodes: int = 300
    """episodes per policy, from episode 0 of the seed (each keeps its path: memory grows with it)"""
    seed: int = 0
    """evaluation seed (0: the tables' trials)"""
    still_s: float = 4.0
    """s, the window at the end of a trial for "parked\""""
    still_m: float = 0.1
    """m, parked = moved less than this in the last still_s"""
    edge_m: float = 0.5
    """m, "at the edge" = the final position within this of the arena border, or outside it"""
    max_steps: Optional[int] = None
    """override the protocol's time limit (control steps; default: the protocol's)"""
    json: Optional[str] = None


def main(argv: list[str] | None = None) -> int:
    a = parse(TrapAnatomyConfig, argv, prog="python scripts/trap_anatomy.py", description=__doc__)
    import jax.numpy as jnp

    from lstp_jax.evaluate import evaluate_policy
    from lstp_jax.geometry import clearance
    if a.episodes < 1 or a.still_s <= 0 or a.still_m < 0 or a.edge_m < 0:
        raise SystemExit("error: --episodes >= 1, --still-s > 0, --still-m >= 0 and --edge-m >= 0")
    report = {}
    print("| policy | trials | SR / CR / TR % | traps | parked | at the edge | parked at the edge | "
          "final clearance m (median) | path m (median) | goal distance start -> end m (median) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for run in a.runs:
        if not Path(run).exists():
            raise SystemExit(f"error: {run!r} does not exist (a run folder or a checkpoint folder)")
        out = evaluate_policy(run, a.protocol, episodes=a.episodes, seed=a.seed, trajectories=a.episodes,
                              max_steps=a.max_steps, with_records=False)
        cfg = out["_config"]
        traps = []
        for tr in out["trajectories"]:
            sc = tr["scene"]
            for ag, oc in enumerate(tr["outcomes"]):
                if oc != "trap":
                    continue
                f = trap_facts(tr["path"][:, ag], np.asarray(sc.goal[ag]), cfg.world.arena, cfg.robot.dt,
                               a.still_s, a.still_m, a.edge_m)
                pos = jnp.asarray(tr["path"][-1, ag])[None]
                f["final_clearance_m"] = float(clearance(pos, sc.obstacles, cfg.robot.radius)[0][0])
                traps.append({"episode": int(tr["episode"]), "agent": ag, **f})
        n = len(traps)
        cnt = lambda k: sum(t[k] for t in traps)  # noqa: E731
        med = lambda k: float(np.median([t[k] for t in traps])) if traps else float("nan")  # noqa: E731
        both = sum(t["parked"] and t["at_edge"] for t in traps)
        print(f"| {out['policy']} | {out['trials']} | {out['SR']:.1f} / {out['CR']:.1f} / {out['TR']:.1f} | {n} | "
              f"{cnt('parked')} | {cnt('at_edge')} | {both} | {med('final_clearance_m'):.2f} | {med('path_m'):.2f} | "
              f"{med('goal_start_m'):.2f} -> {med('goal_end_m'):.2f} |")
        report[run] = {"policy": out["policy"], "protocol": out["protocol"], "seed": a.seed, "trials": out["trials"],
                       "SR": out["SR"], "CR": out["CR"], "TR": out["TR"], "traps": traps}
    if a.json:
        Path(a.json).write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
