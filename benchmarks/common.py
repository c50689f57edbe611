"""Shared helpers of the benchmark scripts: timing with ``block_until_ready``, markdown tables,
JSON output and a description of the machine.

The development machine is a shared 2-core VM: wall-clock numbers are noisy, so ``timeit``
repeats a call, reports the median (and min) of wall time *and* of this process's CPU time
(less sensitive to other users' load), and ``machine_info`` records the load average.
"""
from __future__ import annotations

import json
import os
import platform
import statistics
import subprocess
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import jax


def block(x: Any) -> Any:
    """``jax.block_until_ready`` on any pytree."""
    return jax.block_until_ready(x)


def timeit(fn: Callable[[], Any], repeats: int = 5, warmup: int = 1) -> dict:
    """Time ``fn()`` (which must return JAX values): median/min wall and CPU seconds."""
    for _ in range(warmup):
        block(fn())
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        block(fn())
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return {"wall_s": statistics.median(wall), "wall_min_s": min(wall), "cpu_s": statistics.median(cpu),
            "cpu_min_s": min(cpu), "repeats": repeats, "wall_all_s": wall}


def best_seconds(fn: Callable[..., Any], args: Sequence[Any], blocks: int, block_s: float = 0.05,
                 reps: int | None = None) -> float:
    """Best time of one call ``fn(*args)`` over ``blocks`` blocks of ``reps`` back-to-back calls
    (``reps`` None: as many as fill about ``block_s``, from a first timing). The best, not the mean:
    the host's speed drifts, and a slowed block would flatter whatever is compared with it."""
    block(fn(*args))
    if reps is None:
        t = time.perf_counter()
        block(fn(*args))
        reps = max(1, int(block_s / max(time.perf_counter() - t, 1e-6)))
    best = float("inf")
    for _ in range(blocks):
        t = time.perf_counter()
        for _ in range(reps):
            out = fn(*args)
        block(out)
        best = min(best, (time.perf_counter() - t) / reps)
    return best


def compile_time(jitted, *args) -> tuple[Any, float]:
    """(compiled executable, seconds spent lowering and compiling ``jitted`` for ``args``)."""
    t0 = time.perf_counter()
    compiled = jitted.lower(*args).compile()
    return compiled, time.perf_counter() - t0


def _git_commit() -> str | None:
    try:
        root = Path(__file__).resolve().parents[1]
        return subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, timeout=5).stdout.strip() or None
    except Exception:  # pragma: no cover
        return None


def machine_info() -> dict:
    """What the numbers were measured on (CPU model, cores, load, versions)."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:  # pragma: no cover
        pass
    return {
        "cpu": cpu, "cores": os.cpu_count(), "load_avg_1m": round(os.getloadavg()[0], 2),
        "python": platform.python_version(), "jax": jax.__version__, "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()], "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "commit": _git_commit(), "time": time.strftime("%Y-%m-%d %H:%M:%S"),
    }


def fmt(v: Any) -> str:
    if isinstance(v, float):
        if v == 0 or 0.01 <= abs(v) < 1e6:
            return f"{v:,.2f}" if abs(v) < 100 else f"{v:,.0f}"
        return f"{v:.3g}"
    return str(v)


def markdown_table(rows: Sequence[dict], columns: Sequence[str] | None = None,
                   headers: Sequence[str] | None = None) -> str:
    """A GitHub markdown table of ``rows`` (dicts), numbers formatted."""
    columns = list(columns or (rows[0].keys() if rows else []))
    headers = list(headers or columns)
    out = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    for r in rows:
        out.append("| " + " | ".join(fmt(r.get(c, "")) for c in columns) + " |")
    return "\n".join(out)


def write_json(path: str | Path, payload: dict) -> Path:
    """Write ``payload`` plus ``machine`` info as indented JSON; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = dict(payload)
    data.setdefault("machine", machine_info())
    path.write_text(json.dumps(data, indent=2, sort_keys=True, default=str))
    return path
