"""Scenes, LiDAR beams and trajectories to PNG (matplotlib, Agg backend; no display needed).

* ``draw_scene(scene, config, ...)``: one scene with its obstacles drawn as their true
  footprints (circles, rotated squares, stadiums, walls: each a rectangle Minkowski-summed with
  a disk, ``footprint_outline``), the robots as disks with a heading tick, goals, optional LiDAR
  beams (``beams=True`` casts them from the robots' poses, or pass ranges (A, B)) and optional
  trajectories.
* ``plot_trajectories(results, out)``: the paper's Fig. 5 manner: one panel per policy (a row per
  episode when several are drawn), one colour per agent, starts as circles, goals as stars, the
  path in the agent's colour, failed agents (collision or trap) framed in red at their final
  position. ``results`` are ``evaluate_policy(..., trajectories=k)`` dicts.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

AGENT_CMAP = "tab10"


def _plt():
    import matplotlib
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    return plt


def title_above_panels(fig, title: str | None, fontsize: float = 10.0) -> None:
    """Lay out ``fig`` with ``title`` over all its panels: wrapped to the figure's width and with
    room kept for it, so that it neither runs off the edges nor covers the first row's titles
    (a plain ``suptitle`` + ``tight_layout`` does both when the figure is narrower than the text)."""
    import textwrap
    if not title:
        fig.tight_layout()
        return
    width_in, height_in = fig.get_size_inches()
    chars = max(20, int(width_in * 72 / (0.6 * fontsize)))  # a character is about 0.6 em wide
    text = "\n".join(textwrap.wrap(title, chars)) or title
    lines = text.count("\n") + 1
    fig.suptitle(text, fontsize=fontsize)
    top = 1.0 - (lines * 1.3 * fontsize / 72 + 0.1) / height_in  # the title's lines plus a margin
    fig.tight_layout(rect=(0.0, 0.0, 1.0, top))


def save_figure(fig, out: str | Path, **savefig_kw) -> Path:
    """Lay out ``fig``, write it to ``out`` (its folder created) and close it; returns the path."""
    plt = _plt()
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, **savefig_kw)
    plt.close(fig)
    return out


def footprint_outline(pos: Sequence[float], yaw: float, half: Sequence[float], radius: float,
                      n_arc: int = 24) -> np.ndarray:
    """Closed outline (K, 2) of a rectangle of half-extents ``half`` (local frame, rotated by
    ``yaw`` about ``pos``) Minkowski-summed with a disk of ``radius``: a circle for half = 0, a
    rotated rectangle for radius = 0, a stadium for hy = 0."""
    hx, hy = float(half[0]), float(half[1])
    r = float(radius)
    if r <= 0:
        pts = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]], float)
    else:
        pts = []
        for k, (cx, cy) in enumerate([(hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy)]):
            a = np.linspace(k * math.pi / 2, (k + 1) * math.pi / 2, n_arc // 4 + 1)
            pts.append(np.stack([cx + r * np.cos(a), cy + r * np.sin(a)], -1))
        pts = np.concatenate(pts, 0)
    c, s = math.cos(float(yaw)), math.sin(float(yaw))
    rot = np.array([[c, -s], [s, c]])
    return pts @ rot.T + np.asarray(pos, float)[None]


def draw_obstacles(ax, obstacles: Any, color: str = "0.55", alpha: float = 0.85) -> None:
    """Every valid footprint of an ``Obstacles`` pytree as a filled polygon."""
    from matplotlib.patches import Polygon
    o = {k: np.asarray(getattr(obstacles, k)) for k in ("pos", "yaw", "half", "radius", "valid")}
    for i in range(o["pos"].shape[0]):
        if not o["valid"][i]:
            continue
        poly = footprint_outline(o["pos"][i], o["yaw"][i], o["half"][i], o["radius"][i])
        ax.add_patch(Polygon(poly, closed=True, facecolor=color, edgecolor="0.3", lw=0.6, alpha=alpha, zorder=1))


def _agent_colors(n: int):
    plt = _plt()
    cmap = plt.get_cmap(AGENT_CMAP)
    return [cmap(i % 10) for i in range(n)]


def _setup_axes(ax, arena, title=None, points=None):
    """Axes over the arena, widened to show ``points`` (N, 2) outside it (e.g. circle starts)."""
    w, h = float(arena[0]), float(arena[1])
    lo, hi = np.array([-w / 2, -h / 2]), np.array([w / 2, h / 2])
    if points is not None and len(points):
        pts = np.asarray(points, float).reshape(-1, 2)
        lo, hi = np.minimum(lo, pts.min(0)), np.maximum(hi, pts.max(0))
    ax.set_xlim(lo[0] - 0.3, hi[0] + 0.3)
    ax.set_ylim(lo[1] - 0.3, hi[1] + 0.3)
    ax.set_aspect("equal")
    ax.add_patch(_plt().Rectangle((-w / 2, -h / 2), w, h, fill=False, ls="--", lw=0.6, ec="0.5", zorder=0))
    ax.tick_params(labelsize=6)
    if title:
        ax.set_title(title, fontsize=8)


def _robot(ax, p, yaw, radius, color, edge="k", lw=0.8, zorder=4):
    from matplotlib.patches import Circle
    ax.add_patch(Circle(p, radius, facecolor=color, edgecolor=edge, lw=lw, alpha=0.9, zorder=zorder))
    if yaw is not None:
        ax.plot([p[0], p[0] + 1.4 * radius * math.cos(yaw)], [p[1], p[1] + 1.4 * radius * math.sin(yaw)],
                color="k", lw=0.8, zorder=zorder + 1)


def _fail_frame(ax, p, radius, zorder=6):
    from matplotlib.patches import Rectangle
    s = 2.6 * radius
    ax.add_patch(Rectangle((p[0] - s / 2, p[1] - s / 2), s, s, fill=False, ec="red", lw=1.6, zorder=zorder))


def draw_scene(scene: Any, config: Any = None, pos: Any = None, yaw: Any = None, beams: Any = None,
               trajectories: Any = None, outcomes: Sequence[str] | None = None, ax=None,
               out: str | Path | None = None, title: str | None = None, beam_stride: int = 1):
    """Draw a scene (obstacles, robots, goals) and optionally LiDAR beams and trajectories.

    ``pos`` / ``yaw``: robot poses (A, 2) / (A,) (default: the scene's starts). ``beams``: None,
    ``True`` (noise-free ray casting from the poses with ``config.lidar``) or ranges (A, B).
    ``trajectories``: (T, A, 2). ``outcomes``: per agent; failed ones are framed in red.
    Writes ``out`` (PNG) when given; returns the axes.
    """
    plt = _plt()
    from .config import Config
    config = Config() if config is None else config
    radius = config.robot.radius
    pos = np.asarray(scene.start_pos if pos is None else pos, float)
    yaw = np.asarray(scene.start_yaw if yaw is None else yaw, float)
    goal = np.asarray(scene.goal, float)
    a = pos.shape[0]
    fig = None
    if ax is None:
        fig, ax = plt.subplots(figsize=(5, 5), dpi=120)
    _setup_axes(ax, config.world.arena, title, np.concatenate([pos, goal]))
    draw_obstacles(ax, scene.obstacles)
    colors = _agent_colors(a)
    if beams is not None and beams is not False:
        if beams is True:
            import jax
            import jax.numpy as jnp
            from .sensor import scan
            import dataclasses
            lid = dataclasses.replace(config.lidar, noise_std=0.0, dropout=0.0)
            cast = jax.jit(scan, static_argnums=(4, 5))  # one compile (persistently cacheable)
            ranges = np.asarray(cast(jax.random.PRNGKey(0), jnp.asarray(pos, jnp.float32),
                                     jnp.asarray(yaw, jnp.float32), scene.obstacles, lid, float(radius)))
        else:
            ranges = np.asarray(beams, float)
        lid = config.lidar
        ang = -lid.fov / 2 + np.arange(ranges.shape[1]) * (lid.fov / (ranges.shape[1] - 1))
        for i in range(a):
            th = yaw[i] + ang[::beam_stride]
            r = ranges[i, ::beam_stride]
            ends = pos[i][None] + r[:, None] * np.stack([np.cos(th), np.sin(th)], -1)
            segs = np.stack([np.broadcast_to(pos[i], ends.shape), ends], 1)
            from matplotlib.collections import LineCollection
            hit = r < lid.max_range - 1e-3
            ax.add_collection(LineCollection(segs, colors=[(1, 0.2, 0.2, 0.5) if h else (0.2, 0.6, 1.0, 0.25)
                                                           for h in hit], linewidths=0.5, zorder=2))
    if trajectories is not None:
        tr = np.asarray(trajectories, float)
        for i in range(a):
            ax.plot(tr[:, i, 0], tr[:, i, 1], color=colors[i], lw=1.0, zorder=3)
    for i in range(a):
        ax.plot(*goal[i], marker="*", ms=9, color=colors[i], mec="k", mew=0.5, zorder=5)
        _robot(ax, pos[i], yaw[i], radius, colors[i])
        if outcomes is not None and outcomes[i] != "success":
            _fail_frame(ax, pos[i], radius)
    if out is not None:
        (fig or ax.figure).savefig(out, bbox_inches="tight")
        if fig is not None:
            plt.close(fig)
    return ax


def plot_trajectories(results: Sequence[dict], out: str | Path, title: str | None = None,
                      max_episodes: int | None = None) -> Path:
    """Fig. 5-style panels: one row per policy, one column per recorded episode."""
    plt = _plt()
    results = [r for r in results if r.get("trajectories")]
    if not results:
        raise ValueError("plot_trajectories: no result carries trajectories (evaluate with trajectories=k)")
    cols = max(len(r["trajectories"]) for r in results)
    if max_episodes:
        cols = min(cols, max_episodes)
    rows = len(results)
    fig, axes = plt.subplots(rows, cols, figsize=(3.4 * cols, 3.5 * rows), dpi=130, squeeze=False)
    for c, r in enumerate(results):
        cfg = r["_config"]
        for k in range(cols):
            ax = axes[c, k]
            if k >= len(r["trajectories"]):
                ax.axis("off")
                continue
            tr = r["trajectories"][k]
            scene = tr["scene"]
            path = np.asarray(tr["path"], float)
            a = path.shape[1]
            colors = _agent_colors(a)
            ok = sum(o == "success" for o in tr["outcomes"])
            ends = np.concatenate([np.asarray(scene.start_pos), np.asarray(scene.goal), path.reshape(-1, 2)])
            _setup_axes(ax, cfg.world.arena, f"{r['policy']}\nepisode {tr['episode']}: {ok}/{a} arrived", ends)
            draw_obstacles(ax, scene.obstacles)
            radius = cfg.robot.radius
            for i in range(a):
                ax.plot(path[:, i, 0], path[:, i, 1], color=colors[i], lw=1.0, zorder=3)
                s = np.asarray(scene.start_pos)[i]
                ax.plot(*s, marker="o", ms=4, color=colors[i], mec="k", mew=0.4, zorder=4)
                ax.plot(*np.asarray(scene.goal)[i], marker="*", ms=9, color=colors[i], mec="k", mew=0.5, zorder=5)
                _robot(ax, path[-1, i], None, radius, colors[i], lw=0.5)
                if tr["outcomes"][i] != "success":
                    _fail_frame(ax, path[-1, i], radius)
    title_above_panels(fig, title)
    out = Path(out)
    fig.savefig(out)
    plt.close(fig)
    return out
