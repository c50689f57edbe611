"""The training log's finals table from ``lstp_jax.evaluate --json`` files: one row per policy,
one column per protocol (SR / CR / TR %), and with ``--mean`` the mean and SR range over the rows.

    python scripts/finals_table.py docs/attempt37/final/*.json [--mean] [--intervals] [--json OUT]

Each file is one ``python -m lstp_jax.evaluate ... --json`` report; every policy in it becomes a
row, labelled by its run folder (the name before ``/checkpoints/`` or ``/step_``) or by its
``policy`` label. The columns are the protocols met, in the order ``table1``, ``table2``,
``table2-orig``, ``table1-orig``, then any other; ``--intervals`` adds each rate's 95 % Wilson
interval from the report. A policy measured twice on one protocol (two files) is an error: the
table would have to pick one.
"""
from __future__ import annotations

import json
import statistics
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Optional

import tyro

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lstp_jax.cli import parse  # noqa: E402

ORDER = ("table1", "table2", "table2-orig", "table1-orig")


@dataclass(frozen=True)
class FinalsTableConfig:
    """``python scripts/finals_table.py FILE [...]``."""

    files: Annotated[tuple[str, ...], tyro.conf.Positional]
    """``lstp_jax.evaluate --json`` reports"""
    mean: bool = False
    """add the mean over the rows of each protocol (SR / CR / TR) and the rows' SR range"""
    intervals: bool = False
    """print each rate with its 95 % Wilson interval (the report's ``SR_ci`` / ``CR_ci`` / ``TR_ci``)"""
    json: Optional[str] = None
    """also write the table as JSON here"""


def row_label(result: dict) -> str:
    """A result's run folder name (``runs/a37-s0/checkpoints/step_000000501`` -> ``a37-s0``), or its
    ``policy`` label where it has no path (NH-ORCA)."""
    path = result.get("path")
    if not path:
        return str(result["policy"])
    parts = Path(path).parts
    for i, part in enumerate(parts):
        if part == "checkpoints" and i > 0:
            return parts[i - 1]
    return Path(path).name


def collect(files: tuple[str, ...]) -> dict[str, dict[str, dict]]:
    """``{label: {protocol: {"SR", "CR", "TR", "trials"}}}`` from the reports."""
    table: dict[str, dict[str, dict]] = {}
    for f in files:
        p = Path(f)
        if not p.is_file():
            raise FileNotFoundError(f"{f}: no such file")
        try:
            report = json.loads(p.read_text())
            results = report["results"]
        except (json.JSONDecodeError, KeyError, TypeError) as e:
            raise ValueError(f"{f}: not an lstp_jax.evaluate --json report ({e})") from None
        for r in results:
            label, protocol = row_label(r), r.get("protocol") or report.get("protocol")
            cells = table.setdefault(label, {})
            if protocol in cells:
                raise ValueError(f"{f}: {label} on {protocol} is already in {cells[protocol]['file']}")
            cells[protocol] = dict(SR=float(r["SR"]), CR=float(r["CR"]), TR=float(r["TR"]),
                                   trials=int(r["trials"]), file=f,
                                   **{f"{k}_ci": [float(x) for x in r[f"{k}_ci"]] for k in ("SR", "CR", "TR")
                                      if f"{k}_ci" in r})
    return table


def protocols(table: dict[str, dict[str, dict]]) -> list[str]:
    seen = {p for cells in table.values() for p in cells}
    return [p for p in ORDER if p in seen] + sorted(seen - set(ORDER))


def summary(table: dict[str, dict[str, dict]], protos: list[str]) -> dict[str, dict]:
    """Per protocol: the mean SR / CR / TR over the rows that have it, their count and SR range."""
    out = {}
    for p in protos:
        cells = [c[p] for c in table.values() if p in c]
        out[p] = {k: statistics.fmean(c[k] for c in cells) for k in ("SR", "CR", "TR")}
        out[p].update(rows=len(cells), SR_min=min(c["SR"] for c in cells), SR_max=max(c["SR"] for c in cells))
    return out


def _with_intervals(**c) -> str:
    ci = lambda k: f" [{c[k + '_ci'][0]:.1f}, {c[k + '_ci'][1]:.1f}]" if k + "_ci" in c else ""  # noqa: E731
    return " / ".join(f"{c[k]:.1f}{ci(k)}" for k in ("SR", "CR", "TR"))


def markdown(table: dict[str, dict[str, dict]], mean: bool, intervals: bool = False) -> str:
    protos = protocols(table)
    plain = "{SR:.1f} / {CR:.1f} / {TR:.1f}".format
    fmt = _with_intervals if intervals else plain
    lines = ["| policy | " + " | ".join(f"`{p}` SR / CR / TR %" for p in protos) + " |",
             "|---|" + "---|" * len(protos)]
    for label, cells in table.items():
        lines.append(f"| `{label}` | " + " | ".join(fmt(**cells[p]) if p in cells else "-" for p in protos) + " |")
    if mean and table:
        s = summary(table, protos)
        lines.append("| mean | " + " | ".join(plain(**s[p]) for p in protos) + " |")
        lines.append("| SR range | " + " | ".join(f"{s[p]['SR_min']:.1f}-{s[p]['SR_max']:.1f}" for p in protos) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    cfg = parse(FinalsTableConfig, argv, prog="python scripts/finals_table.py", description=__doc__.split("\n\n")[0])
    try:
        table = collect(cfg.files)
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if not table:
        print("error: the reports hold no results", file=sys.stderr)
        return 2
    print(markdown(table, cfg.mean, cfg.intervals))
    if cfg.json:
        protos = protocols(table)
        Path(cfg.json).write_text(json.dumps({"rows": table, "mean": summary(table, protos) if cfg.mean else None},
                                             indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
