"""How wide is the way, and what does each policy do there? Every single-robot trial of a protocol
is sorted by its *bottleneck margin*, and each policy's outcomes are tabulated per class.

    python scripts/bottleneck_outcomes.py RUN [RUN ...] [--protocol table1] [--episodes 300] [--seed 5] [--json OUT]

The bottleneck margin of a trial is the largest clearance ``m`` of ``--margins`` (metres beyond the
robot's radius, on both sides of it) at which the grid planner of ``lstp_jax.feasibility`` still
finds a path from the start to the goal among the static obstacles: a trial of margin 0.3 has a
way whose narrowest gap is at least 2 (r + 0.3) wide, one of margin 0.01 only a gap the body
passes with a centimetre to spare; "none" has no path even at the first margin (the planner's
infeasible trials). Each policy runs the same trials with ``lstp_jax.evaluate`` (deterministic
actions). Prints one markdown table: per class, the trials and each policy's SR / CR / TR %.

Traps (time-outs) that concentrate in the narrow classes say the policy will not thread a gap it
could pass; traps in the wide classes say something else stops it where the way is open.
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


@dataclass(frozen=True)
class BottleneckConfig:
    """``python scripts/bottleneck_outcomes.py RUN [...]``."""

    runs: Annotated[tuple[str, ...], tyro.conf.Positional]
    """policies: run folders or checkpoint folders"""
    protocol: str = "table1"
    """a single-robot random-world protocol (lstp_jax.protocols)"""
    episodes: int = 300
    """trials, from episode 0 of the seed"""
    seed: int = 5
    """evaluation seed (5: neither the tables' 0 nor the screening's 3)"""
    margins: tuple[float, ...] = (0.01, 0.05, 0.10, 0.15, 0.20, 0.30)
    """m beyond the robot radius, increasing: the classes' edges"""
    res: float = 0.04
    """m, the planner's grid cell"""
    json: Optional[str] = None
    """also write the classes and every trial's margin and outcomes as JSON here"""
    plot: Optional[str] = None
    """also draw (PNG) up to --plot-trials trials that the first run leaves trapped in the widest class
    that has any, every run on the same trials (one row per run)"""
    plot_trials: int = 6
    """trials in --plot"""


def bottleneck_margins(obstacles, starts: np.ndarray, goals: np.ndarray, config, margins, res: float) -> np.ndarray:
    """Per trial (one start and goal per scene, arrays of the scenes' leading axis): the largest of
    ``margins`` at which a path exists, -1 where none does at the first."""
    import jax

    from lstp_jax.feasibility import shortest_paths
    r = config.robot.radius
    out = np.full(len(starts), -1.0)
    for e in range(len(starts)):
        obs = jax.tree.map(lambda x: x[e], obstacles)
        for m in margins:  # the margins increase: the first without a path ends the search
            if not np.isfinite(shortest_paths(obs, starts[e:e + 1], goals[e:e + 1], config, res, grow=r + m)[0]):
                break
            out[e] = m
    return out


def plot_open_traps(a: BottleneckConfig, bott: np.ndarray, outcomes: dict, margins) -> None:
    """``--plot``: the first run's traps in the widest class that has any, every run's paths there."""
    from lstp_jax.evaluate import evaluate_policy
    from lstp_jax.viz import plot_trajectories
    first = outcomes[a.runs[0]]
    for m in sorted(margins, reverse=True):
        pick = [int(i) for i in np.nonzero((bott == m) & (first == "trap"))[0]][: a.plot_trials]
        if pick:
            break
    else:
        print("\n--plot: the first run has no trap in any class with a path; nothing drawn")
        return
    results = []
    for run in a.runs:
        r = evaluate_policy(run, a.protocol, max(pick) + 1, a.seed, trajectories=max(pick) + 1, with_records=False)
        r["trajectories"] = [t for t in r["trajectories"] if t["episode"] in pick]
        results.append(r)
    plot_trajectories(results, a.plot, title=f"{a.protocol}, seed {a.seed}: traps of {Path(a.runs[0]).name} where the "
                      f"planner's way keeps >= {m:g} m beyond the body (episodes {', '.join(map(str, pick))})")
    print(f"\nwrote {a.plot}")


def main(argv: list[str] | None = None) -> int:
    a = parse(BottleneckConfig, argv, prog="python scripts/bottleneck_outcomes.py", description=__doc__)
    import jax

    from lstp_jax.evaluate import evaluate_policy
    from lstp_jax.protocols import episode_keys, eval_config, get_protocol, sample_scenes
    margins = tuple(float(m) for m in a.margins)
    if a.episodes < 1 or a.res <= 0 or not margins or any(m <= 0 for m in margins) or list(margins) != sorted(margins):
        raise SystemExit("error: --episodes >= 1, --res > 0 and --margins positive and increasing")
    for run in a.runs:
        if not Path(run).exists():
            raise SystemExit(f"error: {run!r} does not exist (a run folder or a checkpoint folder)")
    cfg = eval_config(get_protocol(a.protocol))
    if cfg.world.num_agents != 1 or cfg.world.layout != "random" or cfg.world.walls:
        raise SystemExit(f"error: --protocol {a.protocol!r}: a single-robot random world without walls is needed")
    keys = episode_keys(a.seed, range(a.episodes))
    scenes, _ = sample_scenes(cfg, keys)
    scenes = jax.device_get(scenes)
    bott = bottleneck_margins(scenes.obstacles, np.asarray(scenes.start_pos[:, 0]), np.asarray(scenes.goal[:, 0]),
                              cfg, margins, a.res)
    outcomes, labels = {}, {}
    for run in a.runs:
        ev = evaluate_policy(run, a.protocol, a.episodes, a.seed)
        outcomes[run] = np.array([r["outcome"] for r in ev["records"]])
        labels[run] = f"`{Path(run).name}` SR / CR / TR %"
    print(f"Bottleneck classes of `{a.protocol}` (seed {a.seed}, {a.episodes} trials; margin = the widest clearance "
          f"beyond the {cfg.robot.radius} m radius at which the planner finds a path)\n")
    print("| bottleneck margin m | trials | " + " | ".join(labels[r] for r in a.runs) + " |")
    print("|---|---|" + "---|" * len(a.runs))
    rows = []
    for c in (-1.0,) + margins:
        idx = np.nonzero(bott == c)[0]
        if not len(idx):
            continue
        cells = {r: {k: float(100 * np.mean(outcomes[r][idx] == k)) for k in ("success", "collision", "trap")}
                 for r in a.runs}
        rows.append({"margin_m": c, "trials": int(len(idx)), "outcomes": cells})
        name = "none (< %g)" % margins[0] if c < 0 else f"{c:g}"
        print(f"| {name} | {len(idx)} | " + " | ".join(
            "{success:.0f} / {collision:.0f} / {trap:.0f}".format(**cells[r]) for r in a.runs) + " |")
    if a.plot:
        plot_open_traps(a, bott, outcomes, margins)
    if a.json:
        Path(a.json).write_text(json.dumps({"protocol": a.protocol, "seed": a.seed, "episodes": a.episodes,
                                            "margins": margins, "res": a.res, "classes": rows,
                                            "bottleneck_margin": bott.tolist(),
                                            "trial_outcomes": {r: outcomes[r].tolist() for r in a.runs}}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
