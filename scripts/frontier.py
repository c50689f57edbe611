"""Collisions against traps across evaluations: does a change move the policy along a frontier or
move the frontier?

    python scripts/frontier.py EVAL.json [EVAL.json ...] [--protocol table1] [--out docs/figures/table1_frontier.png] [--json OUT]

Each EVAL is an ``lstp_jax.evaluate --json`` file. For every result of ``--protocol`` in them the
script prints its SR / CR / TR and CR + TR (the failures), and the correlation of CR with TR over
the results. Points on a line CR + TR = constant are one frontier: a change that only trades
collisions for traps (a dearer collision, a margin) slides along it, while a gain in skill moves
the point towards the origin. The figure plots TR against CR with the iso-SR lines and the issue's
target region (SR >= 80 % and CR <= 10 %: CR + TR <= 20); a point's label is its file name with
``eval_`` and the protocol stripped.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Optional

import numpy as np
import tyro

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from failure_anatomy import load_results  # noqa: E402  (this script's folder)
from lstp_jax.cli import parse, write_json  # noqa: E402
from lstp_jax.viz import save_figure  # noqa: E402


def read_results(paths, protocol: str) -> list[dict]:
    """One row per result of ``protocol`` in the evaluation JSON files (several policies per file
    give several rows)."""
    rows = []
    for p in paths:
        p = Path(p)
        results = load_results(p, records=False)
        label = p.stem.removeprefix("eval_").removesuffix(f"_{protocol}")
        for r in results:
            if r.get("protocol") != protocol:
                continue
            rows.append({"label": label if len(results) == 1 else f"{label}:{r.get('policy')}", "file": str(p),
                         "SR": float(r["SR"]), "CR": float(r["CR"]), "TR": float(r["TR"]),
                         "failures": float(r["CR"]) + float(r["TR"]), "trials": int(r["trials"])})
    if not rows:
        raise SystemExit(f"error: no {protocol} result in the files")
    return rows


def correlation(x, y) -> float:
    """Pearson's r of two sequences; NaN with fewer than three points or a constant one."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    if len(x) < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return float("nan")
    return float(np.corrcoef(x, y)[0, 1])


@dataclass(frozen=True)
class FrontierConfig:
    """``python scripts/frontier.py EVAL.json [...]``."""

    files: Annotated[tuple[str, ...], tyro.conf.Positional]
    protocol: str = "table1"
    """the protocol whose results are read from the files"""
    out: str = "docs/figures/table1_frontier.png"
    """the figure (PNG)"""
    json: Optional[str] = None
    """also write the rows and the correlation as JSON here"""


def main(argv: list[str] | None = None) -> dict:
    a = parse(FrontierConfig, argv, prog="python scripts/frontier.py", description=__doc__)
    rows = read_results(a.files, a.protocol)
    corr = correlation([r["CR"] for r in rows], [r["TR"] for r in rows])
    fails = [r["failures"] for r in rows]
    print(f"| {a.protocol} result | trials | SR % | CR % | TR % | CR + TR % |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['label']} | {r['trials']} | {r['SR']:.1f} | {r['CR']:.1f} | {r['TR']:.1f} | {r['failures']:.1f} |")
    print(f"\n{len(rows)} results: CR + TR {min(fails):.1f}-{max(fails):.1f} % (mean {sum(fails) / len(fails):.1f}); "
          f"corr(CR, TR) = {corr:.2f}")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.4, 4.6), dpi=130)
    top = max(60.0, max(max(r["CR"], r["TR"]) for r in rows) + 5)
    for sr in range(40, 100, 10):
        f = 100 - sr
        ax.plot([0, f], [f, 0], color="0.8", lw=0.8, zorder=0)
        ax.annotate(f"SR {sr}", (f / 2, f / 2), fontsize=6, color="0.5", ha="center")
    ax.fill([0, 10, 10, 0], [0, 0, 10, 20], color="tab:green", alpha=0.15, label="target: SR >= 80, CR <= 10")
    ax.scatter([r["CR"] for r in rows], [r["TR"] for r in rows], c="tab:blue", s=18, zorder=3)
    for r in rows:
        ax.annotate(r["label"], (r["CR"], r["TR"]), fontsize=5.5, xytext=(3, 2), textcoords="offset points")
    ax.set_xlim(0, top), ax.set_ylim(0, top)
    ax.set_xlabel(f"{a.protocol} CR %")
    ax.set_ylabel(f"{a.protocol} TR %")
    ax.set_title(f"{a.protocol}: {len(rows)} evaluations, CR + TR {min(fails):.0f}-{max(fails):.0f} %, "
                 f"corr(CR, TR) = {corr:.2f}", fontsize=9)
    ax.legend(fontsize=7, loc="upper right")
    ax.grid(alpha=0.3)
    print(f"wrote {save_figure(fig, a.out)}")
    summary = {"protocol": a.protocol, "rows": rows, "corr_CR_TR": corr,
               "command": "python scripts/frontier.py " + " ".join(argv if argv is not None else sys.argv[1:])}
    if a.json:
        write_json(a.json, summary)
    return summary


if __name__ == "__main__":
    main()
