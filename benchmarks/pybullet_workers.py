"""Wall time of the PyBullet side of an evaluation with one process and with worker processes.

    python benchmarks/pybullet_workers.py [CKPT] [--protocol table2-orig] [--episodes 4] [--workers 2] [--seed 0] [--json OUT]

Runs ``pybullet_check.eval.bullet_results`` on the same ``--episodes`` scenes twice, with one
process and with ``--workers`` spawned processes (the worker start-up and the actor's compile in
each worker included), checks that both give the same per-trial outcomes, steps and hits, and
prints the wall times and their ratio. The machine should be otherwise idle: each worker needs a
core of its own.
"""
from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Optional

import numpy as np
import tyro

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lstp_jax.cli import parse, write_json  # noqa: E402
from pybullet_check import eval as pe  # noqa: E402


@dataclass(frozen=True)
class PybulletWorkersConfig:
    """``python benchmarks/pybullet_workers.py [CKPT]``: every field is a flag."""

    checkpoint: Annotated[str, tyro.conf.Positional] = "checkpoints/lstp"
    """run folder, checkpoint folder, or 'orca'"""
    protocol: str = "table2-orig"
    episodes: int = 4
    """episodes (each a PyBullet scene run to its end)"""
    workers: int = 2
    """worker processes of the second run"""
    seed: int = 0
    json: Optional[str] = None
    """write the timings here"""


def same_results(a: dict, b: dict, keys: tuple[str, ...] = ("arrived", "collided", "steps")) -> bool:
    """Whether two ``bullet_results`` (or ``run_bullet_episode`` results) agree on every array of
    ``keys`` and of their ``hit`` records."""
    arrays = [(a[k], b[k]) for k in keys] + [(a["hit"][k], b["hit"][k]) for k in a["hit"]]
    return all(np.array_equal(x, y) for x, y in arrays)


def refuse(**counts: int) -> bool:
    """Whether a PyBullet benchmark cannot run (a count below 1, no PyBullet installed); if so,
    says why on stderr."""
    low = [f"--{k}" for k, v in counts.items() if v < 1]
    why = f"{' and '.join(low)} must be >= 1" if low else pe._PYBULLET_ERROR
    if why is not None:
        print(f"error: {why}", file=sys.stderr)
    return why is not None


def main(argv: list[str] | None = None) -> int:
    a = parse(PybulletWorkersConfig, argv, prog="python benchmarks/pybullet_workers.py", description=__doc__)
    if refuse(episodes=a.episodes, workers=a.workers):
        return 2
    try:
        policy = pe.load_policy(a.checkpoint)
    except pe.EvalError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    cfg = pe.eval_config(a.protocol, policy.config, None)
    scenes = pe.episode_scenes(cfg, a.seed, a.episodes, None)
    runs = {}
    for w in (1, a.workers):
        t = time.perf_counter()
        res = pe.bullet_results(policy, cfg, scenes, a.seed, workers=w)
        runs[w] = (time.perf_counter() - t, res)
    t1, r1 = runs[1]
    tw, rw = runs[a.workers]
    same = same_results(r1, rw)
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    print(f"\n{a.checkpoint}, {a.protocol}, {a.episodes} episodes ({a.episodes * cfg.world.num_agents} agent-trials, "
          f"{r1['control_steps']} control steps), seed {a.seed}; {os.cpu_count()} cores, load {load[0]:.1f}\n")
    print("| processes | wall s | x one process | same per-trial results |\n|---|---|---|---|")
    print(f"| 1 | {t1:.1f} | 1.00 | |")
    print(f"| {a.workers} | {tw:.1f} | {t1 / tw:.2f} | {'yes' if same else 'NO'} |")
    if a.json:
        write_json(a.json, {"checkpoint": a.checkpoint, "protocol": a.protocol, "episodes": a.episodes,
                            "seed": a.seed, "workers": a.workers, "wall_s_one": t1, "wall_s_workers": tw,
                            "speedup": t1 / tw, "same_results": same,
                            "control_steps": r1["control_steps"], "load_average": list(load)})
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
