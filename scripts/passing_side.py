"""Do the robots of a circle swap share a passing convention? For each agent-trial of a
``layout="circle"`` protocol, the signed lateral offset of the robot from its straight start-goal
line at the moment it passes closest to the centre (positive = to its left), and the same offset
where it first comes within ``--pre-radius`` of the centre, before the meeting: a robot that
collides at the meeting stops near the centre, which pulls its closest-point offset towards 0,
so the first figure is partly an effect of the outcome; the second is not.

    python scripts/passing_side.py CKPT [CKPT ...] [--protocol table2-orig] [--episodes 8] [--seed 3]

A roundabout (every robot keeping the centre on its left) shows as nearly all offsets negative;
no convention as about half on each side. Prints one row per checkpoint: SR, the share of robots
passing to the left and the median absolute offset.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import numpy as np
import tyro

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lstp_jax.cli import parse  # noqa: E402
from lstp_jax.config import preset  # noqa: E402
from lstp_jax.evaluate import evaluate_policy  # noqa: E402
from lstp_jax.protocols import get_protocol  # noqa: E402


def signed_offsets(points: np.ndarray, starts: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """(A,) signed distances (left +) of each point (A, 2) from its robot's start-goal line."""
    d = goals - starts
    at = points - starts
    return (d[:, 0] * at[:, 1] - d[:, 1] * at[:, 0]) / np.linalg.norm(d, axis=-1)


def lateral_offsets(paths: np.ndarray, starts: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """(A,) signed offsets (left +) from each start-goal line where each path (T, A, 2) comes
    closest to the origin."""
    k = np.argmin(np.linalg.norm(paths, axis=-1), axis=0)  # (A,) the step closest to the centre
    return signed_offsets(paths[k, np.arange(paths.shape[1])], starts, goals)


def offsets_entering(paths: np.ndarray, starts: np.ndarray, goals: np.ndarray, radius: float) -> np.ndarray:
    """(A,) signed offsets (left +) from each start-goal line at the first step each path (T, A, 2)
    is within ``radius`` of the origin; NaN for a robot that never gets that close."""
    inside = np.linalg.norm(paths, axis=-1) <= radius  # (T, A)
    k = np.argmax(inside, axis=0)
    return np.where(inside.any(axis=0), signed_offsets(paths[k, np.arange(paths.shape[1])], starts, goals), np.nan)


def passing_side(ckpt: str, protocol: str = "table2-orig", episodes: int = 8, seed: int = 3,
                 pre_radius: float = 3.0) -> dict:
    layout = preset(get_protocol(protocol).preset).world.layout  # checked before any evaluation
    if layout != "circle":
        raise SystemExit(f"error: protocol {protocol!r} is not a circle swap (layout {layout!r})")
    r = evaluate_policy(ckpt, protocol, episodes, seed, trajectories=episodes)
    arrays = [(np.asarray(t["path"]), np.asarray(t["scene"].start_pos), np.asarray(t["scene"].goal))
              for t in r["trajectories"]]
    off = np.concatenate([lateral_offsets(*a) for a in arrays])
    pre = np.concatenate([offsets_entering(*a, pre_radius) for a in arrays])
    pre = pre[np.isfinite(pre)]
    return {"checkpoint": ckpt, "SR": r["SR"], "trials": int(off.size), "left_share": float((off > 0).mean()),
            "median_abs_offset_m": float(np.median(np.abs(off))), "mean_offset_m": float(off.mean()),
            "pre_radius_m": pre_radius, "pre_trials": int(pre.size),
            "pre_left_share": float((pre > 0).mean()) if pre.size else float("nan"),
            "pre_mean_offset_m": float(pre.mean()) if pre.size else float("nan")}


@dataclass(frozen=True)
class PassingSideConfig:
    """``python scripts/passing_side.py CKPT [CKPT ...]``."""

    checkpoint: Annotated[tuple[str, ...], tyro.conf.Positional]
    """run or checkpoint folders"""
    protocol: str = "table2-orig"
    """a circle-swap protocol (table1-orig, table2-orig)"""
    episodes: int = 8
    """episodes per checkpoint"""
    seed: int = 3
    """evaluation seed (a screening seed, not the tables' 0)"""
    pre_radius: float = 3.0
    """m from the centre: where the offset before the meeting is read"""


def main(argv=None) -> int:
    args = parse(PassingSideConfig, argv, prog="python scripts/passing_side.py", description=__doc__.split("\n\n")[0])
    missing = [c for c in args.checkpoint if not Path(c).exists()]
    if missing or not args.checkpoint:
        print(f"error: checkpoint(s) {missing or '(none given)'} do not exist", file=sys.stderr)
        return 2
    if not args.pre_radius > 0:
        print(f"error: pre_radius = {args.pre_radius!r} is invalid; allowed: > 0", file=sys.stderr)
        return 2
    print("| checkpoint | SR % | passing to the left % | median abs offset (m) | mean offset (m) | "
          f"left at {args.pre_radius:g} m % | mean offset at {args.pre_radius:g} m (m) |")
    print("|---|---|---|---|---|---|---|")
    for c in args.checkpoint:
        r = passing_side(c, args.protocol, args.episodes, args.seed, args.pre_radius)
        print(f"| {c} | {r['SR']:.1f} | {100 * r['left_share']:.0f} | {r['median_abs_offset_m']:.2f} | "
              f"{r['mean_offset_m']:+.2f} | {100 * r['pre_left_share']:.0f} | {r['pre_mean_offset_m']:+.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
