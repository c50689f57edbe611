"""Wall time of NH-ORCA's PyBullet episodes with and without the LiDAR scans it never reads.

    python benchmarks/pybullet_blind.py [--protocol table2] [--episodes 2] [--max-steps 600] [--repeats 3] [--seed 0] [--json OUT]

NH-ORCA acts on the true positions and velocities, so ``pybullet_check.eval`` runs it as a
``BlindActor`` and casts no rays. This runs the same ``--episodes`` scenes (episodes 0.., the
scenes of ``lstp_jax.evaluate``) in one process with the ``BlindActor`` and with the same actor
wrapped in a plain callable (taken to read its frames: one ``rayTestBatch`` per control step and
its noise drawn), the two interleaved ``--repeats`` times. It checks that both give the same
per-robot outcomes, steps, hits and paths, and prints the median wall time of each and their
ratio. One core; the machine should be otherwise idle.
"""
from __future__ import annotations

import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import machine_info  # noqa: E402
from benchmarks.pybullet_workers import refuse, same_results  # noqa: E402
from lstp_jax.cli import parse, write_json  # noqa: E402
from lstp_jax.protocols import eval_config  # noqa: E402
from pybullet_check import eval as pe  # noqa: E402


@dataclass(frozen=True)
class PybulletBlindConfig:
    """``python benchmarks/pybullet_blind.py``: every field is a flag."""

    protocol: str = "table2"
    episodes: int = 2
    """scenes, each run to its end or to --max-steps"""
    max_steps: Optional[int] = 600
    """T_max in 60 Hz steps (None: the protocol's)"""
    repeats: int = 3
    seed: int = 0
    json: Optional[str] = None
    """write the timings here"""


def main(argv: list[str] | None = None) -> int:
    a = parse(PybulletBlindConfig, argv, prog="python benchmarks/pybullet_blind.py", description=__doc__)
    if refuse(episodes=a.episodes, repeats=a.repeats):
        return 2
    cfg = eval_config(a.protocol, max_steps=a.max_steps)
    scenes = pe.episode_scenes(cfg, a.seed, a.episodes, None)
    blind = pe.make_bullet_actor(pe.load_policy("orca"), cfg)
    variants = {"BlindActor (no scans)": blind, "plain callable (every scan)": lambda *x: blind(*x)}

    def run(actor) -> tuple[float, list[dict], int]:
        t0 = time.perf_counter()
        out = [pe.run_bullet_episode(sc, cfg, actor, pe.bullet_rng(a.seed, e), record=True) for e, sc in enumerate(scenes)]
        return time.perf_counter() - t0, out, sum(int(r["path"].shape[0]) - 1 for r in out)

    run(blind)  # compile the actor and the clearance / contact functions
    times: dict[str, list[float]] = {k: [] for k in variants}
    results, steps = {}, 0
    for _ in range(a.repeats):
        for name, actor in variants.items():
            t, results[name], steps = run(actor)
            times[name].append(t)
    names = list(variants)
    same = all(same_results(x, y, keys=("arrived", "collided", "steps", "path"))
               for x, y in zip(results[names[0]], results[names[1]]))
    med = {k: statistics.median(v) for k, v in times.items()}
    print(f"NH-ORCA in PyBullet, {a.protocol}, {a.episodes} episodes ({steps} control steps), median of {a.repeats}\n")
    print("| actor | wall s | control steps / s | x plain |")
    print("|---|---|---|---|")
    for k in names:
        print(f"| {k} | {med[k]:.2f} | {steps / med[k]:.0f} | {med[names[1]] / med[k]:.2f} |")
    m = machine_info()
    print(f"\nsame outcomes, steps, hits and paths: {same}; {m['cpu']}, {m['cores']} cores, load {m['load_avg_1m']}")
    if a.json:
        write_json(a.json, {"protocol": a.protocol, "episodes": a.episodes, "max_steps": a.max_steps, "seed": a.seed,
                            "control_steps": steps, "wall_s": times, "median_s": med, "same_results": same,
                            "speedup": med[names[1]] / med[names[0]], "machine": m})
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
