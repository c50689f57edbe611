"""Is an evaluation trial solvable at all? A grid planner over the static obstacles.

``python -m lstp_jax.feasibility --protocol table1`` draws the protocol's evaluation scenes (the
same scenes as ``lstp_jax.evaluate`` with the same ``--seed``) and, for every agent, asks whether
a collision-free path for the robot's disk exists from its start to its goal among the static
obstacles, and how long the shortest one is. With ``--records EVAL.json`` (a JSON written by
``lstp_jax.evaluate --json`` on the same protocol and seed) it splits each policy's outcomes by
that answer: the success rate a policy could reach at best is the feasible fraction.

Method: the robot is a disk, so its configuration space is the plane minus the footprints grown
by ``robot.radius + reward.collision_distance``. That set is sampled on a square grid of cell
``--res`` (free when the cell centre is), covering the arena plus a margin wider than any
footprint reaches (the world has no walls, so everything outside is one open region); paths
move between 8-neighbour cells (a diagonal move needs both orthogonal cells free, so no corner
is cut). Feasible = start and goal cells in one connected region; the length is Dijkstra's
over that graph (an overestimate of the Euclidean shortest path by at most 8.3 %, the
8-neighbour metric's worst case, plus a cell or two). Other robots, the time limit and the
dynamics are left out: this is an upper bound for SR, not a prediction.
"""
from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .cli import parse
from .config import Config
from .geometry import footprint_sdf
from .types import Obstacles


def grown_radius(config: Config) -> float:
    """The robot's disk grown by the collision distance: the clearance a free cell needs."""
    return config.robot.radius + config.reward.collision_distance


def grid_axes(config: Config, res: float, margin: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Cell-centre coordinates (x, y) covering the arena plus ``margin`` (default: the largest
    footprint extent + the grown radius + 2 cells, so the outer ring is free)."""
    w = config.world
    if margin is None:
        reach = max(w.sphere_radius, w.cube_size / math.sqrt(2.0), w.capsule_radius + w.capsule_length / 2,
                    w.cylinder_radius)
        margin = reach + grown_radius(config) + 2 * res
    hx, hy = w.arena[0] / 2 + margin, w.arena[1] / 2 + margin
    nx, ny = int(math.ceil(2 * hx / res)), int(math.ceil(2 * hy / res))
    xs = -hx + res * (np.arange(nx) + 0.5)
    ys = -hy + res * (np.arange(ny) + 0.5)
    return xs.astype(np.float32), ys.astype(np.float32)


@jax.jit
def _min_sdf(points: jax.Array, obs: Obstacles) -> jax.Array:
    return jax.lax.map(lambda p: jnp.min(footprint_sdf(p, obs), axis=-1), points)


def free_mask(obs: Obstacles, xs: np.ndarray, ys: np.ndarray, grow: float) -> np.ndarray:
    """(ny, nx) bool: the disk of radius ``grow`` centred at the cell centre clears every footprint."""
    gx, gy = np.meshgrid(xs, ys)
    flat = np.stack([gx.ravel(), gy.ravel()], -1)
    flat = np.concatenate([flat, np.zeros(((-len(flat)) % 1024, 2), np.float32)])  # whole rows of 1024
    d = np.asarray(_min_sdf(jnp.asarray(flat.reshape(-1, 1024, 2)), obs)).ravel()[: gx.size]
    return (d > grow).reshape(gx.shape)


def _graph(free: np.ndarray, res: float):
    """Sparse 8-neighbour graph over the free cells (diagonals only past two free orthogonals)."""
    from scipy.sparse import coo_matrix
    ny, nx = free.shape
    idx = np.arange(ny * nx).reshape(ny, nx)
    rows, cols, wts = [], [], []

    def link(a_sl, b_sl, ok, w):
        rows.append(idx[a_sl][ok])
        cols.append(idx[b_sl][ok])
        wts.append(np.full(int(ok.sum()), w))

    right = free[:, :-1] & free[:, 1:]
    link((slice(None), slice(None, -1)), (slice(None), slice(1, None)), right, res)
    up = free[:-1, :] & free[1:, :]
    link((slice(None, -1), slice(None)), (slice(1, None), slice(None)), up, res)
    d = res * math.sqrt(2.0)
    diag = free[:-1, :-1] & free[1:, 1:] & free[:-1, 1:] & free[1:, :-1]
    link((slice(None, -1), slice(None, -1)), (slice(1, None), slice(1, None)), diag, d)
    link((slice(None, -1), slice(1, None)), (slice(1, None), slice(None, -1)), diag, d)
    r, c, w = np.concatenate(rows), np.concatenate(cols), np.concatenate(wts)
    n = ny * nx
    return coo_matrix((np.concatenate([w, w]), (np.concatenate([r, c]), np.concatenate([c, r]))), shape=(n, n)).tocsr()


def cell_of(p: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> tuple[int, int]:
    """(row, col) of the cell containing point ``p``."""
    res = float(xs[1] - xs[0])
    col = int(np.clip(np.floor((p[0] - (xs[0] - res / 2)) / res), 0, len(xs) - 1))
    row = int(np.clip(np.floor((p[1] - (ys[0] - res / 2)) / res), 0, len(ys) - 1))
    return row, col


def shortest_paths(obs: Obstacles, starts: np.ndarray, goals: np.ndarray, config: Config,
                   res: float = 0.02, grow: float | None = None) -> np.ndarray:
    """Shortest collision-free path length (m) from each start to its goal among the static
    obstacles (inf where none exists): (A,). ``grow``: the clearance a free cell needs from every
    footprint (default ``grown_radius(config)``: the robot's disk plus the collision distance)."""
    from scipy.sparse.csgraph import dijkstra
    xs, ys = grid_axes(config, res)
    grow = grown_radius(config) if grow is None else float(grow)
    free = free_mask(obs, xs, ys, grow)
    g = _graph(free, res)
    out = np.full(len(starts), np.inf)
    nx = len(xs)
    for i, (s, t) in enumerate(zip(np.asarray(starts), np.asarray(goals))):
        (rs, cs), (rt, ct) = cell_of(s, xs, ys), cell_of(t, xs, ys)
        if not (free[rs, cs] and free[rt, ct]):
            continue  # a start or goal cell inside the grown obstacles (never for valid scenes)
        dist = dijkstra(g, indices=rs * nx + cs, min_only=True)
        d = dist[rt * nx + ct]
        if np.isfinite(d):
            # the cell centres are up to res / sqrt(2) from the true start and goal
            out[i] = d + np.hypot(*(s - [xs[cs], ys[rs]])) + np.hypot(*(t - [xs[ct], ys[rt]]))
    return out


def protocol_paths(protocol: str, episodes: int | None = None, seed: int = 0, res: float = 0.02,
                   progress: bool = True) -> dict:
    """Shortest-path lengths of every agent-trial of an evaluation protocol."""
    from .protocols import episode_keys, eval_config, get_protocol, sample_scenes
    proto = get_protocol(protocol)
    cfg = eval_config(proto)
    if cfg.world.walls or cfg.world.layout != "random":
        raise ValueError(f"protocol {protocol!r}: the planner covers the random layout without walls only")
    n = proto.episodes if episodes is None else episodes
    keys = episode_keys(seed, range(n))
    scenes, _ = sample_scenes(cfg, keys)
    scenes = jax.device_get(scenes)
    rows = []
    it = range(n)
    if progress:
        from tqdm.auto import tqdm
        it = tqdm(it, desc=f"planning {protocol}", unit="scene")
    for e in it:
        obs = jax.tree.map(lambda x: x[e], scenes.obstacles)
        lengths = shortest_paths(obs, scenes.start_pos[e], scenes.goal[e], cfg, res)
        for a, L in enumerate(lengths):
            straight = float(np.linalg.norm(scenes.goal[e][a] - scenes.start_pos[e][a]))
            rows.append({"episode": e, "agent": a, "path_m": None if not np.isfinite(L) else float(L),
                         "straight_m": straight})
    return {"protocol": protocol, "seed": seed, "res": res, "episodes": n, "trials": rows,
            "max_seconds": proto.max_seconds, "v_max": cfg.robot.v_max,
            "_scenes": scenes, "_config": cfg}


def plot_infeasible(plan: dict, out: str | Path, max_panels: int = 6) -> int:
    """Draw up to ``max_panels`` infeasible agent-trials: the robot centre's free space (white),
    the grown obstacles (grey), the footprints, start (circle) and goal (star). Returns the
    number of panels drawn (0: nothing infeasible, no file written)."""
    from .viz import _plt, draw_obstacles
    bad = [t for t in plan["trials"] if t["path_m"] is None][:max_panels]
    if not bad:
        return 0
    plt = _plt()
    scenes, cfg = plan["_scenes"], plan["_config"]
    xs, ys = grid_axes(cfg, plan["res"])
    grow = grown_radius(cfg)
    cols = min(3, len(bad))
    rows = math.ceil(len(bad) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 4 * rows), squeeze=False)
    for ax, t in zip(axes.ravel(), bad):
        e, a = t["episode"], t["agent"]
        obs = jax.tree.map(lambda x: x[e], scenes.obstacles)
        free = free_mask(obs, xs, ys, grow)
        r = plan["res"] / 2
        ax.imshow(free, origin="lower", cmap="gray", vmin=-1, vmax=1,
                  extent=(xs[0] - r, xs[-1] + r, ys[0] - r, ys[-1] + r), zorder=0)
        draw_obstacles(ax, obs)
        sp, g = np.asarray(scenes.start_pos[e][a]), np.asarray(scenes.goal[e][a])
        ax.plot(*sp, "o", color="tab:blue", ms=7, zorder=3)
        ax.plot(*g, "*", color="tab:red", ms=12, zorder=3)
        ax.set_title(f"episode {e}, agent {a}: no path", fontsize=9)
        ax.set_aspect("equal")
        ax.set_xlim(xs[0], xs[-1])
        ax.set_ylim(ys[0], ys[-1])
    for ax in axes.ravel()[len(bad):]:
        ax.axis("off")
    fig.suptitle(f"{plan['protocol']} (seed {plan['seed']}): trials with no collision-free path "
                 f"(white: where the robot's centre fits, grid {plan['res']} m)", fontsize=10)
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return len(bad)


def summarize(plan: dict, records: dict | None = None) -> dict:
    """Feasible fraction, path-length statistics and (with an evaluate JSON) outcomes by feasibility."""
    trials = plan["trials"]
    feas = np.array([t["path_m"] is not None for t in trials])
    paths = np.array([t["path_m"] for t in trials if t["path_m"] is not None], float)
    ratio = np.array([t["path_m"] / t["straight_m"] for t in trials if t["path_m"] is not None])
    out = {"trials": len(trials), "feasible_pct": 100.0 * feas.mean(),
           "path_m_median": float(np.median(paths)) if len(paths) else None,
           "detour_ratio_median": float(np.median(ratio)) if len(ratio) else None,
           "within_time_pct": 100.0 * float(np.mean([t["path_m"] is not None and
                                                    t["path_m"] / plan["v_max"] <= plan["max_seconds"]
                                                    for t in trials])),
           "policies": []}
    if records is not None:
        if records.get("protocol") != plan["protocol"]:
            raise ValueError(f"--records is for protocol {records.get('protocol')!r}, not {plan['protocol']!r}")
        index = {(t["episode"], t["agent"]): t["path_m"] is not None for t in trials}
        for r in records["results"]:
            if int(r.get("seed", 0)) != int(plan["seed"]):
                raise ValueError(f"--records {r['policy']}: seed {r.get('seed')} differs from --seed {plan['seed']}")
            recs = [x for x in r.get("records", []) if (x["episode"], x["agent"]) in index]
            if not recs:
                continue
            by = {True: [], False: []}
            for x in recs:
                by[index[(x["episode"], x["agent"])]].append(x["outcome"])
            row = {"policy": r["policy"], "trials": len(recs)}
            for k, name in ((True, "feasible"), (False, "infeasible")):
                o = by[k]
                row[f"{name}_trials"] = len(o)
                for oc, key in (("success", "SR"), ("collision", "CR"), ("trap", "TR")):
                    row[f"{name}_{key}"] = 100.0 * o.count(oc) / len(o) if o else None
            out["policies"].append(row)
    return out


def _fmt(v):
    return "-" if v is None else f"{v:.1f}"


@dataclass(frozen=True)
class FeasibilityConfig:
    """``python -m lstp_jax.feasibility``: every field is a flag."""

    protocol: str = "table1"
    """an evaluation protocol of the random layout (table1, table2)"""
    episodes: Optional[int] = None
    """episodes (None: the protocol's)"""
    seed: int = 0
    """evaluation seed (as lstp_jax.evaluate --seed)"""
    res: float = 0.02
    """grid cell, m, in (0, 0.1]"""
    records: Optional[str] = None
    """an lstp_jax.evaluate --json file of the same protocol and seed"""
    json: Optional[str] = None
    """write the per-trial path lengths and the summary here"""
    plot: Optional[str] = None
    """draw up to 6 infeasible trials to this PNG"""
    no_progress: bool = False
    """no progress bar"""


def main(argv: Sequence[str] | None = None) -> int:
    a = parse(FeasibilityConfig, argv, prog="python -m lstp_jax.feasibility", description=__doc__.split("\n\n")[0])
    if not (0 < a.res <= 0.1):
        print(f"error: --res {a.res} must be in (0, 0.1] m", file=sys.stderr)
        return 2
    if a.episodes is not None and a.episodes < 1:
        print(f"error: --episodes {a.episodes} is invalid; allowed: >= 1", file=sys.stderr)
        return 2
    for flag, out in (("--json", a.json), ("--plot", a.plot)):
        if out and not Path(out).absolute().parent.is_dir():
            print(f"error: {flag} {out!r}: its folder does not exist", file=sys.stderr)
            return 2
    records = None
    if a.records:
        p = Path(a.records)
        if not p.is_file():
            print(f"error: --records {a.records!r}: no such file", file=sys.stderr)
            return 2
        try:
            records = json.loads(p.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            print(f"error: --records {a.records!r} is not JSON ({e})", file=sys.stderr)
            return 2
        if not isinstance(records, dict) or not isinstance(records.get("results"), list):
            print(f"error: --records {a.records!r}: not an lstp_jax.evaluate --json file (no 'results' list)",
                  file=sys.stderr)
            return 2
        if records.get("protocol") != a.protocol:
            print(f"error: --records {a.records!r} is for protocol {records.get('protocol')!r}, not "
                  f"--protocol {a.protocol!r}", file=sys.stderr)
            return 2
    try:
        plan = protocol_paths(a.protocol, a.episodes, a.seed, a.res, progress=not a.no_progress)
        s = summarize(plan, records)
    except (ValueError, KeyError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"{a.protocol}, seed {a.seed}, {s['trials']} agent-trials, grid {a.res} m: "
          f"feasible {s['feasible_pct']:.1f} %, within the {plan['max_seconds']:.1f} s limit at v_max "
          f"{s['within_time_pct']:.1f} %, median shortest path {_fmt(s['path_m_median'])} m "
          f"(x{s['detour_ratio_median']:.2f} the straight line)")
    if s["policies"]:
        print("\n| policy | trials | feasible: SR / CR / TR | infeasible: SR / CR / TR |\n|---|---|---|---|")
        for r in s["policies"]:
            print(f"| {r['policy']} | {r['trials']} | {_fmt(r['feasible_SR'])} / {_fmt(r['feasible_CR'])} / "
                  f"{_fmt(r['feasible_TR'])} ({r['feasible_trials']}) | {_fmt(r['infeasible_SR'])} / "
                  f"{_fmt(r['infeasible_CR'])} / {_fmt(r['infeasible_TR'])} ({r['infeasible_trials']}) |")
    if a.plot:
        k = plot_infeasible(plan, a.plot)
        print(f"wrote {a.plot} ({k} infeasible trials)" if k else "no infeasible trial to plot")
    if a.json:
        keep = {k: v for k, v in plan.items() if not k.startswith("_")}
        Path(a.json).write_text(json.dumps({"plan": keep, "summary": s}, indent=1))
        print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
