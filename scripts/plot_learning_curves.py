"""Learning curves of shipped checkpoints, with their warm-start lineage joined, to one PNG.

    python scripts/plot_learning_curves.py checkpoints/lstp checkpoints/linear-a7 checkpoints/gru-a7 \
        checkpoints/cnn-a7 checkpoints/lstp-conventional-a5 --out docs/learning_curves.png

A shipped folder's ``metrics.csv`` covers its last training command; a warm start
(``--init-params``) left its source's rows beside it as ``warm_start_<run>_metrics.csv``. They are
joined in order, the later segments shifted by the agent-steps before them, and the joins are
drawn as dotted lines. Panels: training success and collision rate of finished agent-episodes
(moving average), policy entropy and curriculum stage over agent-steps.
"""
from __future__ import annotations

import csv
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import numpy as np
import tyro

from lstp_jax.cli import cli_fail, parse


def read_rows(path: Path) -> dict[str, np.ndarray]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return {}
    return {k: np.array([float(r[k]) if r[k] not in ("", None) else np.nan for r in rows]) for k in rows[0]}


def lineage(folder: Path) -> list[tuple[str, dict[str, np.ndarray]]]:
    """[(segment name, metrics)] oldest first: the warm-start sources, then the folder's own."""
    if not (folder / "metrics.csv").is_file():
        raise FileNotFoundError(f"{folder / 'metrics.csv'} does not exist: is {str(folder)!r} a shipped checkpoint?")
    segs = [(folder.name, with_stage_names(read_rows(folder / "metrics.csv"), folder / "config.json"))]
    config = folder / "config.json"
    # follow the --init-params chain back: each source's config names the next source
    while config.is_file() and (src := json.loads(config.read_text())["train"].get("init_params")):
        src = Path(src)
        is_ckpt = (src / "meta.json").is_file() or (src / "meta" / "meta.json").is_file()  # either layout
        name = (src.parent.parent if is_ckpt else src).name
        rows = folder / f"warm_start_{name}_metrics.csv"
        if not rows.is_file():
            break
        config = folder / f"warm_start_{name}_config.json"
        segs.insert(0, (name, with_stage_names(read_rows(rows), config)))
    return segs


STAGE_ORDER = ["single-5", "single-15", "single-30", "multi-10", "multi-10-swap"]
"""the stage axis, easiest first; a stage not listed here is appended when a run names it, so every
curve of one plot shares the axis and its labels"""


def with_stage_names(m: dict, config: Path) -> dict:
    """Replace the per-run stage index by the stage's place in ``STAGE_ORDER`` (runs list their
    own --stages, so index 0 is single-5 in one run and single-30 in another)."""
    if not m or not config.is_file():
        return m
    stages = json.loads(config.read_text())["train"]["stages"]
    STAGE_ORDER.extend(s for s in dict.fromkeys(stages) if s not in STAGE_ORDER)
    m = dict(m)
    m["stage"] = np.array([STAGE_ORDER.index(stages[int(i)]) for i in m["stage"]], float)
    return m


def joined(segs):
    """Concatenate segments, shifting agent-steps; returns (metrics, join points in agent-steps)."""
    out: dict[str, list] = {}
    offset, joins = 0.0, []
    for i, (_, m) in enumerate(segs):
        if not m:
            continue
        if i:
            joins.append(offset)
        for k, v in m.items():
            out.setdefault(k, []).append(v + offset if k == "agent_steps" else v)
        offset += float(m["agent_steps"][-1])
    return {k: np.concatenate(v) for k, v in out.items()}, joins


def smooth(x: np.ndarray, n: int) -> np.ndarray:
    n = max(1, min(n, len(x)))
    return np.convolve(x, np.ones(n) / n, mode="valid")


def plot(folders: list[Path], out: Path, window: int = 20) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    panels = [("SR", "training success rate (finished agent-episodes)"), ("CR", "training collision rate"),
              ("entropy", "policy entropy"), ("stage", "curriculum stage")]
    fig, axes = plt.subplots(1, 4, figsize=(18, 4))
    for j, folder in enumerate(folders):
        m, joins = joined(lineage(folder))
        colour = f"C{j}"
        x = m["agent_steps"]
        for ax, (k, title) in zip(axes, panels):
            y = m[k] if k == "stage" else smooth(m[k], window)
            ax.plot(x[len(x) - len(y):], y, color=colour, label=folder.name, lw=1.2)
            for xj in joins:
                ax.axvline(xj, color=colour, ls=":", lw=1)
            ax.set_title(title, fontsize=10)
            ax.set_xlabel("agent-steps")
    axes[0].legend(fontsize=8)
    axes[3].set_yticks(range(len(STAGE_ORDER)), STAGE_ORDER)
    fig.suptitle(f"shipped checkpoints: training curves ({window}-update moving average; dotted: a warm start "
                 "continues from the curve before it)", fontsize=10)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


@dataclass(frozen=True)
class PlotCurvesConfig:
    """``python scripts/plot_learning_curves.py FOLDER...``: every field is a flag."""

    folders: Annotated[tuple[str, ...], tyro.conf.Positional, tyro.conf.arg(metavar="FOLDER")]
    """shipped checkpoint folders (or run folders), one or more"""
    out: str = "docs/learning_curves.png"
    """the PNG to write"""
    window: int = 20
    """moving-average window in updates"""


def main(argv=None) -> int:
    a = parse(PlotCurvesConfig, argv, prog="python scripts/plot_learning_curves.py",
              description=__doc__.split("\n\n")[0])
    if not a.folders:
        return cli_fail("give at least one FOLDER")
    try:
        print(plot([Path(f) for f in a.folders], Path(a.out), a.window))
    except FileNotFoundError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
