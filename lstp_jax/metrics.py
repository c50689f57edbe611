"""Evaluation metrics of SPEC §9: per agent-trial outcomes, SR / CR / TR / AS, Wilson intervals,
and markdown tables in the layout of the paper's Tables I and II.

A *trial* is one agent in one evaluation episode. Its outcome is

* ``success``   it reached its goal within T_max steps without any collision before;
* ``collision`` it collided first (a collision on the arrival step counts as a collision,
  as the simulator does: ``arrived = ... & ~collided``);
* ``trap``      neither within T_max (time-out).

SR + CR + TR = 100 % exactly (every trial has exactly one outcome). AS is the mean number of
steps of the successful trials (NaN when there are none). Rates carry 95 % Wilson score
intervals (``wilson_interval``); AS carries the standard deviation of the successful steps.

Records are plain dicts ``{"episode", "agent", "outcome", "steps"}`` (plus ``"hit"``, what a
collision hit, when the simulator says; ``collision_kinds`` counts them) so they go to JSON as they
are. ``PAPER_TABLE1`` / ``PAPER_TABLE2`` hold the paper's rows (SPEC §9) so a table can be
printed beside them (``markdown_table(..., paper=PAPER_TABLE1)``).
"""
from __future__ import annotations

import math
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

SUCCESS, COLLISION, TRAP = "success", "collision", "trap"
OUTCOMES = (SUCCESS, COLLISION, TRAP)

Z95 = 1.959963984540054
"""The two-sided 95 % standard normal quantile used by the Wilson intervals."""

POLICY_LABELS = {"orca": "NH-ORCA", "cnn": "CNN policy", "gru": "GRU policy", "linear": "Linear policy",
                 "lstp": "LSTP-Net"}
"""Row names of the paper's tables per policy type."""

PAPER_TABLE1: dict[str, dict[str, float]] = {
    "NH-ORCA": {"SR": 79.20, "CR": 17.80, "TR": 3.00, "AS": 342.49},
    "CNN policy": {"SR": 96.60, "CR": 0.90, "TR": 2.50, "AS": 337.05},
    "GRU policy": {"SR": 95.7, "CR": 3.1, "TR": 1.2, "AS": 420.65},
    "Linear policy": {"SR": 99.20, "CR": 0.70, "TR": 0.10, "AS": 355.68},
    "LSTP-Net": {"SR": 98.20, "CR": 1.70, "TR": 0.10, "AS": 403.10},
}
"""Paper Table I: 1 agent, 30 obstacles, 8 x 8 m, 1000 trials (SR/CR/TR in %, AS in 60 Hz steps)."""

PAPER_TABLE2: dict[str, dict[str, float]] = {
    "NH-ORCA": {"SR": 77.26, "CR": 20.44, "TR": 2.30, "AS": 499.78},
    "CNN policy": {"SR": 83.39, "CR": 14.93, "TR": 1.68, "AS": 486.49},
    "GRU policy": {"SR": 87.10, "CR": 9.26, "TR": 3.64, "AS": 640.38},
    "Linear policy": {"SR": 86.13, "CR": 13.86, "TR": 0.01, "AS": 463.20},
    "LSTP-Net": {"SR": 92.97, "CR": 2.63, "TR": 4.40, "AS": 822.77},
}
"""Paper Table II: 10 agents, 35 obstacles, 10 x 10 m, 100 episodes x 10 agents."""

ORIG_CODE_TABLE1: dict[str, dict[str, float]] = {
    "NH-ORCA": {"SR": 41.8, "CR": 31.5, "TR": 26.7, "AS": 1361, "trials": 1000},
    "CNN policy": {"SR": 97.6, "CR": 0.0, "TR": 2.4, "AS": 1291, "trials": 1000},
    "GRU policy": {"SR": 96.4, "CR": 3.0, "TR": 0.6, "AS": 1249, "trials": 1000},
    "Linear policy": {"SR": 98.0, "CR": 1.9, "TR": 0.1, "AS": 1188, "trials": 1000},
    "LSTP-Net": {"SR": 99.4, "CR": 0.6, "TR": 0.0, "AS": 2723, "trials": 500},
}
"""The original code's own result files for 1 robot / 30 obstacles (``artifacts/data/*_1_30.json``
of ``xrdiao/LSTP-Nav``: ``ORCA``, ``Agent_IJRR``, ``Agent_Lstm``, ``Agent_Linear``,
``Agent_Lstm_Attn``; env ``circle``, obstacles in 20 x 20 m): arrival radius 2.3 m, AS in its
40 Hz steps, ``trials`` as in each file."""

ORIG_CODE_TABLE2: dict[str, dict[str, float]] = {
    "NH-ORCA": {"SR": 23.0, "CR": 31.0, "TR": 46.0, "AS": 2210, "trials": 500},
    "CNN policy": {"SR": 77.5, "CR": 9.9, "TR": 12.5, "AS": 1655, "trials": 1000},
    "GRU policy": {"SR": 73.6, "CR": 26.3, "TR": 0.1, "AS": 1709, "trials": 1000},
    "Linear policy": {"SR": 62.4, "CR": 37.5, "TR": 0.1, "AS": 1630, "trials": 500},
    "LSTP-Net": {"SR": 97.8, "CR": 2.1, "TR": 0.1, "AS": 3145, "trials": 100},
}
"""The same for 10 robots / 35 obstacles (``artifacts/data/*_10_35.json``)."""

REFERENCES: dict[str, list[tuple[str, dict]]] = {
    "table1": [("paper", PAPER_TABLE1)],
    "table2": [("paper", PAPER_TABLE2)],
    "table1-orig": [("paper", PAPER_TABLE1), ("orig code", ORIG_CODE_TABLE1)],
    "table2-orig": [("paper", PAPER_TABLE2), ("orig code", ORIG_CODE_TABLE2)],
}
"""Reference rows per protocol: (label, rows); the ``-orig`` protocols also get the original
code's own result files, measured in the world those protocols rebuild."""

PAPER_TABLES = {protocol: dict(refs)["paper"] for protocol, refs in REFERENCES.items()}
"""The paper's rows of each protocol (its "paper" reference)."""


# ------------------------------------------------------------------------------------------
# outcomes
# ------------------------------------------------------------------------------------------
def classify(arrival_step: int | None, collision_step: int | None, t_max: int) -> str:
    """Outcome of one trial from the (1-based) step of its first arrival / first collision.

    ``None`` (or a negative number) means the event never happened. Events after ``t_max`` do
    not count. A collision on or before the arrival step makes it a collision.
    """
    a = arrival_step if arrival_step is not None and arrival_step >= 0 and arrival_step <= t_max else None
    c = collision_step if collision_step is not None and collision_step >= 0 and collision_step <= t_max else None
    if c is not None and (a is None or c <= a):
        return COLLISION
    if a is not None:
        return SUCCESS
    return TRAP


def outcomes_from_flags(arrived: Any, collided: Any) -> np.ndarray:
    """Vectorised outcome of trials that ended with the given flags (evaluation mode: an agent
    freezes at its first event, so at most one flag is set; if both are, collision wins)."""
    arrived = np.asarray(arrived, bool)
    collided = np.asarray(collided, bool)
    out = np.full(arrived.shape, TRAP, dtype=object)
    out[arrived] = SUCCESS
    out[collided] = COLLISION
    return out


HIT_KIND_NAMES = ("robot", "obstacle", "wall")
"""What a collision can hit (``lstp_jax.env.HIT_KINDS`` without "none")."""


def make_records(episodes: Sequence[int], arrived: Any, collided: Any, steps: Any,
                 hits: Mapping[str, Any] | None = None, dt: float | None = None) -> list[dict]:
    """Per-trial records from (E, A) flag and step arrays of the episodes ``episodes`` (E,).

    With ``hits`` (a dict of (E, A) arrays: ``kind`` names, ``index`` and any other per-trial
    numbers, e.g. ``speed``, ``closing_speed``, ``bearing_deg``) every record gets ``"hit"``:
    for a collision ``{"kind", "index", ..., "step"}`` (plus ``"time_s"`` = step x ``dt`` when
    ``dt`` is given), ``None`` otherwise. Without ``hits`` the records are as before."""
    arrived, collided, steps = (np.asarray(x) for x in (arrived, collided, steps))
    out = outcomes_from_flags(arrived, collided)
    hits = None if hits is None else {k: np.asarray(v) for k, v in hits.items()}
    recs = []
    for i, ep in enumerate(episodes):
        for a in range(arrived.shape[1]):
            rec = {"episode": int(ep), "agent": int(a), "outcome": str(out[i, a]), "steps": int(steps[i, a])}
            if hits is not None:
                rec["hit"] = _hit_record(hits, i, a, rec["steps"], dt) if rec["outcome"] == COLLISION else None
            recs.append(rec)
    return recs


def _hit_record(hits: Mapping[str, np.ndarray], i: int, a: int, step: int, dt: float | None) -> dict:
    h: dict[str, Any] = {}
    for k, v in hits.items():
        x = v[i, a]
        if isinstance(x, (str, np.str_)) or v.dtype == object:
            h[k] = str(x)
        elif np.issubdtype(v.dtype, np.integer):
            h[k] = int(x)
        elif np.issubdtype(v.dtype, np.bool_):
            h[k] = bool(x)
        else:
            h[k] = float(x)
    h["step"] = int(step)
    if dt is not None:
        h["time_s"] = float(step * dt)
    return h


def collision_kinds(records: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """Collisions per kind of what was hit: ``{"robot", "obstacle", "wall", "unknown"}`` counts
    (``unknown``: a collision record without ``hit``) and ``"speed"``: the mean relative speed
    (m/s) per kind (NaN when none)."""
    counts = {k: 0 for k in HIT_KIND_NAMES + ("unknown",)}
    speeds: dict[str, list[float]] = {k: [] for k in counts}
    for r in records:
        if r["outcome"] != COLLISION:
            continue
        h = r.get("hit")
        k = h.get("kind") if h else None
        k = k if k in counts and k != "unknown" else "unknown"
        counts[k] += 1
        if h and h.get("speed") is not None:
            speeds[k].append(float(h["speed"]))
    return {**counts, "speed": {k: float(np.mean(v)) if v else math.nan for k, v in speeds.items()}}


# ------------------------------------------------------------------------------------------
# statistics
# ------------------------------------------------------------------------------------------
def wilson_interval(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of a proportion k/n (fractions in [0, 1]); (nan, nan) if n = 0.

    centre = (p + z²/2n) / (1 + z²/n), half-width = z / (1 + z²/n) · sqrt(p(1-p)/n + z²/4n²).
    """
    if n <= 0:
        return (math.nan, math.nan)
    if not 0 <= k <= n:
        raise ValueError(f"wilson_interval: need 0 <= k <= n, got k={k}, n={n}")
    p = k / n
    z2 = z * z
    den = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / den
    half = z / den * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    return (max(0.0, centre - half), min(1.0, centre + half))


def summarize(records: Iterable[Mapping[str, Any]], z: float = Z95) -> dict[str, Any]:
    """SR, CR, TR (percent) with Wilson intervals (``SR_ci`` = [lo, hi] percent), counts,
    ``trials``, AS (mean steps of successes) and ``AS_std``."""
    recs = list(records)
    n = len(recs)
    counts = {o: 0 for o in OUTCOMES}
    succ_steps = []
    for r in recs:
        o = r["outcome"]
        if o not in counts:
            raise ValueError(f"unknown outcome {o!r} in record {dict(r)}; known: {OUTCOMES}")
        counts[o] += 1
        if o == SUCCESS:
            succ_steps.append(float(r["steps"]))
    out: dict[str, Any] = {"trials": n, "counts": counts}
    for key, o in (("SR", SUCCESS), ("CR", COLLISION), ("TR", TRAP)):
        k = counts[o]
        out[key] = 100.0 * k / n if n else math.nan
        lo, hi = wilson_interval(k, n, z)
        out[f"{key}_ci"] = [100.0 * lo, 100.0 * hi]
    out["AS"] = float(np.mean(succ_steps)) if succ_steps else math.nan
    out["AS_std"] = float(np.std(succ_steps)) if succ_steps else math.nan
    return out


# ------------------------------------------------------------------------------------------
# tables
# ------------------------------------------------------------------------------------------
def fmt_number(v: float, nd: int = 2) -> str:
    """``v`` with ``nd`` decimals; an en dash for None or NaN (the tables' empty cell)."""
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{nd}f}"


def _rate_cell(s: Mapping[str, Any], key: str, intervals: bool) -> str:
    cell = fmt_number(s.get(key))
    ci = s.get(f"{key}_ci")
    if intervals and ci is not None and not any(isinstance(c, float) and math.isnan(c) for c in ci):
        cell += f" [{ci[0]:.1f}, {ci[1]:.1f}]"
    return cell


def markdown_table(summaries: Sequence[Mapping[str, Any]], title: str | None = None,
                   paper: Mapping[str, Mapping[str, float]] | None = None, intervals: bool = True,
                   notes: Sequence[str] = (),
                   references: Sequence[tuple[str, Mapping[str, Mapping[str, float]]]] = ()) -> str:
    """One markdown table in the paper's layout: one row per policy, SR / CR / TR (percent, with
    95 % Wilson intervals) and AS (steps). Each summary needs ``policy`` plus ``summarize``'s keys;
    an optional ``trials`` column is shown. ``paper`` appends the paper's rows, marked
    "(paper)", for the policies evaluated (all of them if none matches); ``references``
    appends more such row sets, each marked with its label."""
    head = "| " + (title or "Policy") + " | SR % | CR % | TR % | AS | trials |"
    lines = [head, "|---|---|---|---|---|---|"]
    for s in summaries:
        lines.append(f"| {s['policy']} | {_rate_cell(s, 'SR', intervals)} | {_rate_cell(s, 'CR', intervals)} | "
                     f"{_rate_cell(s, 'TR', intervals)} | {fmt_number(s.get('AS'))} | {s.get('trials', '')} |")
    for label, table in ([("paper", paper)] if paper else []) + list(references):
        names = [n for n in table if any(str(s["policy"]).startswith(n) for s in summaries)] or list(table)
        for name in names:
            p = table[name]
            lines.append(f"| {name} ({label}) | {fmt_number(p['SR'])} | {fmt_number(p['CR'])} | {fmt_number(p['TR'])} | "
                         f"{fmt_number(p['AS'])} | {int(p.get('trials', 1000))} |")
    out = "\n".join(lines)
    if notes:
        out += "\n\n" + "\n".join(f"{n}" for n in notes)
    return out


def strict_json(o: Any) -> Any:
    """``o`` with NaN / inf floats as None and numpy scalars as Python numbers (for
    ``json.dumps(..., allow_nan=False)``): dicts, lists and tuples are converted recursively."""
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, (float, np.floating)):
        o = float(o)
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: strict_json(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [strict_json(v) for v in o]
    return o
