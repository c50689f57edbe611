"""Swap success against the strength of the passing convention, from ``scripts/passing_side.py`` tables.

    python scripts/plot_convention.py TABLE.txt [TABLE.txt ...] [--out docs/figures/convention_vs_sr.png]

Each TABLE is what ``scripts/passing_side.py`` prints (one row per checkpoint: SR, share passing
left, median |offset|, mean offset). The figure plots each checkpoint's SR against its |mean
offset| (a roundabout: every robot off its straight line to the same side, far) and prints the
correlation; a checkpoint's label is its run and update.
"""
from __future__ import annotations

import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import numpy as np
import tyro

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lstp_jax.cli import parse  # noqa: E402
from lstp_jax.viz import save_figure  # noqa: E402

ROW = re.compile(r"^\| (\S+) \| ([\d.]+) \| (\d+) \| ([\d.]+) \| ([+-]?[\d.]+) \|(?: [^|]* \|)*$")  # + later columns


def read_tables(paths) -> list[dict]:
    """The checkpoint rows of ``passing_side.py`` tables."""
    rows = []
    for p in paths:
        if not Path(p).is_file():
            raise SystemExit(f"error: {p!r} is not a file (a table printed by scripts/passing_side.py)")
        for line in Path(p).read_text().splitlines():
            m = ROW.match(line.strip())
            if m:
                rows.append({"checkpoint": m.group(1), "SR": float(m.group(2)), "left_share": float(m.group(3)),
                             "median_abs_offset_m": float(m.group(4)), "mean_offset_m": float(m.group(5))})
    if not rows:
        raise SystemExit("error: no checkpoint row in the tables")
    return rows


@dataclass(frozen=True)
class PlotConventionConfig:
    """``python scripts/plot_convention.py TABLE.txt [...]``."""

    tables: Annotated[tuple[str, ...], tyro.conf.Positional]
    out: str = "docs/figures/convention_vs_sr.png"


def main(argv: list[str] | None = None) -> float:
    a = parse(PlotConventionConfig, argv, prog="python scripts/plot_convention.py", description=__doc__)
    rows = read_tables(a.tables)
    sr = np.array([r["SR"] for r in rows])
    off = np.abs([r["mean_offset_m"] for r in rows])
    corr = float(np.corrcoef(sr, off)[0, 1]) if len(rows) > 2 else float("nan")
    print(f"{len(rows)} checkpoints: corr(SR, |mean offset|) = {corr:.2f}")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=130)
    left = np.array([r["mean_offset_m"] > 0 for r in rows])
    ax.scatter(off[left], sr[left], c="tab:blue", label="robots pass to the left on average")
    ax.scatter(off[~left], sr[~left], c="tab:red", label="to the right")
    for r, x, y in zip(rows, off, sr):
        name = re.sub(r"/checkpoints/step_0*", "@", r["checkpoint"].replace("runs/", ""))
        ax.annotate(name, (x, y), fontsize=6, xytext=(3, 2), textcoords="offset points")
    ax.set_xlabel("|mean lateral offset| where the robots pass the centre (m)")
    ax.set_ylabel("swap SR % (table2-orig, 8 episodes, seed 3)")
    ax.set_title(f"the ten-robot swap succeeds when a wide roundabout holds (r = {corr:.2f})", fontsize=9)
    ax.legend(fontsize=7, loc="lower right")
    ax.grid(alpha=0.3)
    print(f"wrote {save_figure(fig, a.out)}")
    return corr


if __name__ == "__main__":
    main()
