"""The training log's screening rule as one command: each run's last checkpoints on two protocols,
their mean SR per run, the mean over runs, and whether it reaches the bar.

    python scripts/screen_tail.py RUN [RUN ...] [--last 5] [--seed 3] [--out DIR]

For every run, the newest ``--last`` checkpoints are evaluated with ``lstp_jax.evaluate``
(deterministic actions, evaluation seed ``--seed``, kept apart from the final seed 0) on
``table2-orig`` (``--table2-orig-episodes`` scenes of 10 robots) and ``table1``
(``--table1-episodes`` scenes). The rule of attempts 17-26 (docs/training-log.md): a change is
kept only if the mean over runs of the per-run tail means reaches the bar on **both** protocols;
the default bars are attempt 18's two-seed means (62.9 and 69.4). Since attempt 26 the final
checkpoints, the ones that ship, must also reach attempt 18's final checkpoints on the same trials:
the mean over runs of each run's newest checkpoint against ``--final-bar-table2-orig`` /
``--final-bar-table1`` (64.0 and 73.5). With ``--out`` each run's
tables and JSON are written as ``tail_<run>_<protocol>_s<seed>.txt`` / ``.json`` (the JSON
records the ``lstp_jax.evaluate`` command behind it).

Prints one markdown table; returns 0 whether or not the bar is reached (the verdict is printed).
"""
from __future__ import annotations

import contextlib
import io
import json
import math
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Optional

import tyro

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from average_checkpoints import tail_checkpoints  # noqa: E402  (this script's folder)
from lstp_jax import evaluate  # noqa: E402
from lstp_jax.cli import parse  # noqa: E402


@dataclass(frozen=True)
class ScreenConfig:
    """``python scripts/screen_tail.py RUN [...]``."""

    runs: Annotated[tuple[str, ...], tyro.conf.Positional]
    """training run folders (each with at least --last complete checkpoints)"""
    last: int = 5
    """checkpoints per run, the newest"""
    seed: int = 3
    """evaluation seed of the screening (the finals use seed 0)"""
    table2_orig_episodes: int = 10
    """table2-orig scenes per checkpoint (10 robots each: 100 agent-trials)"""
    table1_episodes: int = 100
    """table1 scenes per checkpoint (1 robot each)"""
    bar_table2_orig: float = 62.9
    """the SR % the mean over runs must reach on table2-orig (attempt 18's two-seed mean)"""
    bar_table1: float = 69.4
    """the SR % the mean over runs must reach on table1 (attempt 18's two-seed mean)"""
    final_bar_table2_orig: float = 64.0
    """the SR % the runs' final checkpoints must reach on table2-orig, mean over runs (attempt 18's: 77, 51)"""
    final_bar_table1: float = 73.5
    """the SR % the runs' final checkpoints must reach on table1, mean over runs (attempt 18's: 76, 71)"""
    max_steps: Optional[int] = None
    """T_max in 60 Hz steps (None: the protocols' own; a smaller value only for quick checks)"""
    out: Optional[str] = None
    """folder for each run's evaluation tables and JSON (created if missing)"""


def tail_means(doc: dict) -> list[float]:
    """The SR % of each result of an ``lstp_jax.evaluate`` JSON document, in its order."""
    return [float(r["SR"]) for r in doc["results"]]


def verdict(means: dict[str, list[float]], bars: dict[str, float]) -> tuple[dict[str, float], bool]:
    """The mean over runs per protocol, and whether every protocol reaches its bar."""
    over = {p: sum(v) / len(v) for p, v in means.items()}
    return over, all(over[p] >= bars[p] - 1e-9 for p in bars)


def _label(run: str) -> str:
    return Path(run).resolve().name


def screen(cfg: ScreenConfig) -> dict:
    if cfg.last < 1:
        raise SystemExit(f"error: --last {cfg.last} is invalid; allowed: >= 1")
    for n, flag in ((cfg.table2_orig_episodes, "--table2-orig-episodes"), (cfg.table1_episodes, "--table1-episodes")):
        if n < 1:
            raise SystemExit(f"error: {flag} {n} is invalid; allowed: >= 1")
    for b, flag in ((cfg.bar_table2_orig, "--bar-table2-orig"), (cfg.bar_table1, "--bar-table1"),
                    (cfg.final_bar_table2_orig, "--final-bar-table2-orig"), (cfg.final_bar_table1, "--final-bar-table1")):
        if not (math.isfinite(b) and 0.0 <= b <= 100.0):
            raise SystemExit(f"error: {flag} {b} is invalid; allowed: a SR % in [0, 100]")
    if not cfg.runs:
        raise SystemExit("error: give at least one RUN folder")
    tails = {}
    for run in cfg.runs:
        if not Path(run).is_dir():
            raise SystemExit(f"error: run folder {run!r} does not exist")
        tails[run] = [str(s) for s in tail_checkpoints(run, cfg.last)]
    out = Path(cfg.out) if cfg.out else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    protocols = {"table2-orig": cfg.table2_orig_episodes, "table1": cfg.table1_episodes}
    bars = {"table2-orig": cfg.bar_table2_orig, "table1": cfg.bar_table1}
    final_bars = {"table2-orig": cfg.final_bar_table2_orig, "table1": cfg.final_bar_table1}
    per_ckpt: dict[str, dict[str, list[float]]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for run, ckpts in tails.items():
            per_ckpt[run] = {}
            for proto, episodes in protocols.items():
                stem = f"tail_{_label(run)}_{proto}_s{cfg.seed}"
                js = (out if out is not None else Path(tmp)) / f"{stem}.json"
                argv = [*ckpts, "--protocol", proto, "--episodes", str(episodes), "--seed", str(cfg.seed),
                        "--no-paper", "--no-progress", "--json", str(js)]
                if cfg.max_steps is not None:
                    argv += ["--max-steps", str(cfg.max_steps)]
                text = io.StringIO()
                with contextlib.redirect_stdout(text):
                    rc = evaluate.main(argv)
                if rc != 0:
                    raise SystemExit(f"error: the evaluation of {run} on {proto} failed (exit {rc})")
                if out is not None:
                    (out / f"{stem}.txt").write_text(text.getvalue())
                per_ckpt[run][proto] = tail_means(json.loads(js.read_text()))
                print(f"{_label(run)} {proto}: {', '.join(f'{v:.1f}' for v in per_ckpt[run][proto])}",
                      file=sys.stderr, flush=True)
    run_means = {p: [sum(per_ckpt[r][p]) / len(per_ckpt[r][p]) for r in cfg.runs] for p in protocols}
    over, ok_tail = verdict(run_means, bars)
    finals = {p: [per_ckpt[r][p][-1] for r in cfg.runs] for p in protocols}  # the newest checkpoint of each run
    over_final, ok_final = verdict(finals, final_bars)
    ok = ok_tail and ok_final
    lines = [f"Screening: the last {cfg.last} checkpoints of each run, evaluation seed {cfg.seed}, "
             f"SR % (table2-orig {cfg.table2_orig_episodes * 10} agent-trials, table1 {cfg.table1_episodes})", "",
             "| run | table2-orig | mean | table1 | mean |", "|---|---|---|---|---|"]
    for i, r in enumerate(cfg.runs):
        cells = []
        for p in protocols:
            cells += [", ".join(f"{v:.0f}" for v in per_ckpt[r][p]), f"{run_means[p][i]:.1f}"]
        lines.append(f"| `{_label(r)}` | " + " | ".join(cells) + " |")
    lines.append(f"| mean of the runs | | {over['table2-orig']:.1f} (bar {bars['table2-orig']:.1f}) | "
                 f"| {over['table1']:.1f} (bar {bars['table1']:.1f}) |")
    lines.append(f"| final checkpoints, mean of the runs | {', '.join(f'{v:.0f}' for v in finals['table2-orig'])} | "
                 f"{over_final['table2-orig']:.1f} (bar {final_bars['table2-orig']:.1f}) | "
                 f"{', '.join(f'{v:.0f}' for v in finals['table1'])} | "
                 f"{over_final['table1']:.1f} (bar {final_bars['table1']:.1f}) |")
    short = [part for part, passed in (("the tail means", ok_tail), ("the final checkpoints", ok_final)) if not passed]
    why = "the tail means and the final checkpoints reach every bar" if ok else " and ".join(short) + " fall short"
    lines += ["", f"verdict: {'passes' if ok else 'fails'} the bar ({why})"]
    print("\n".join(lines))
    report = {"runs": list(cfg.runs), "checkpoints": tails, "per_checkpoint_SR": per_ckpt, "run_means": run_means,
              "mean_of_runs": over, "bars": bars, "final_SR": finals, "mean_of_finals": over_final,
              "final_bars": final_bars, "passes_tail": ok_tail, "passes_final": ok_final, "passes": ok, "seed": cfg.seed}
    if out is not None:
        (out / f"screen_s{cfg.seed}.json").write_text(json.dumps(report, indent=2))
    return report


def main(argv: list[str] | None = None) -> int:
    cfg = parse(ScreenConfig, argv, prog="python scripts/screen_tail.py", description=__doc__.split("\n\n")[0])
    screen(cfg)
    return 0


if __name__ == "__main__":
    sys.exit(main())
