"""Draw the first collisions of a policy on a protocol: one panel per colliding episode.

    python scripts/plot_collisions.py [CKPT] [--protocol table1] [--episodes 40] [--seed 0] [--panels 6] [--out PNG]

Evaluates the first ``--episodes`` episodes with their trajectories (``lstp_jax.evaluate``'s
``evaluate_policy``), keeps those in which a robot collided, prints what each hit and draws up to
``--panels`` of them (``lstp_jax.viz.plot_trajectories``; red frames mark the failed robots).
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lstp_jax.cli import parse  # noqa: E402
from lstp_jax.evaluate import evaluate_policy  # noqa: E402
from lstp_jax.viz import plot_trajectories  # noqa: E402


@dataclass(frozen=True)
class PlotCollisionsConfig:
    """``python scripts/plot_collisions.py [CKPT]``."""

    checkpoint: Annotated[str, tyro.conf.Positional] = "checkpoints/lstp"
    """run or checkpoint folder"""
    protocol: str = "table1"
    episodes: int = 40
    """episodes evaluated (with trajectories)"""
    seed: int = 0
    panels: int = 6
    """colliding episodes drawn at most"""
    out: str = "docs/figures/table1_collisions.png"


def main(argv: list[str] | None = None) -> int:
    a = parse(PlotCollisionsConfig, argv, prog="python scripts/plot_collisions.py", description=__doc__)
    r = evaluate_policy(a.checkpoint, a.protocol, a.episodes, a.seed, trajectories=a.episodes)
    hits = {}
    for x in r["records"]:
        if x["outcome"] == "collision":
            hits.setdefault(x["episode"], []).append(x["hit"])
    trs = [t for t in r["trajectories"] if t["episode"] in hits][: a.panels]
    if not trs:
        print(f"no collision in the first {a.episodes} episodes of {a.protocol} (seed {a.seed})")
        return 0
    for t in trs:
        print(f"episode {t['episode']}: " + "; ".join(
            f"{h['kind']} {h['index']} at {h['speed']:.2f} m/s, bearing {h['bearing_deg']:.0f} deg, {h['time_s']:.1f} s"
            for h in hits[t["episode"]]))
    r["trajectories"] = trs
    r["policy"] = f"{a.checkpoint}, {a.protocol} seed {a.seed}"
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    plot_trajectories([r], a.out, title=f"{a.checkpoint}: the first {len(trs)} {a.protocol} collisions (seed {a.seed})")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
