"""Helpers shared by the command lines (``lstp_jax.evaluate``, ``pybullet_check.eval``, ...):
refusing a command line, checking counts, the code version of a result, JSON of numpy values, the
compilation cache."""
from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .metrics import strict_json


def use_compilation_cache() -> None:
    """Keep compiled programs across commands, in ``~/.cache/lstp_jax_jit`` unless
    ``JAX_COMPILATION_CACHE_DIR`` names a folder, the sub-second ones too (unless
    ``JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS`` says otherwise): a command dispatches hundreds of
    small operations eagerly, and compiling them afresh took 20-40 s of every start."""
    import os
    import jax
    if not os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        jax.config.update("jax_compilation_cache_dir", str(Path.home() / ".cache" / "lstp_jax_jit"))
    if not os.environ.get("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"):
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


def code_version(packages: Sequence[str] = ("lstp_jax",), per_file: bool = False) -> dict:
    """The git commit, the uncommitted files of ``packages`` (folders of the repository) and
    hashes of the source files that decide the numbers (as this process imported them):
    ``orca_sha256``, ``env_sha256``, ``geometry_sha256``; with ``per_file``, also
    ``source_sha256`` = {"package/file.py": sha256[:12]} of every module of ``packages``."""
    import hashlib
    import subprocess
    from . import env as env_mod, geometry, orca
    root = Path(__file__).resolve().parents[1]
    out: dict[str, Any] = {}
    try:
        out["commit"] = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                                       timeout=10).stdout.strip() or None
        st = subprocess.run(["git", "status", "--porcelain", "--", *packages], cwd=root, capture_output=True,
                            text=True, timeout=10).stdout
        out["dirty"] = sorted(line[3:] for line in st.splitlines() if line.strip())
    except (OSError, subprocess.SubprocessError):
        out["commit"], out["dirty"] = None, None
    for m in (orca, env_mod, geometry):
        try:
            out[f"{m.__name__.split('.')[-1]}_sha256"] = hashlib.sha256(Path(m.__file__).read_bytes()).hexdigest()[:16]
        except OSError:
            pass
    if per_file:
        out["source_sha256"] = {f"{pkg}/{f.name}": hashlib.sha256(f.read_bytes()).hexdigest()[:12]
                                for pkg in packages for f in sorted((root / pkg).glob("*.py"))}
    return out


def cli_fail(msg: str) -> int:
    """Print ``error: msg`` to stderr; the exit status of a refused command line (2)."""
    print(f"error: {msg}", file=sys.stderr)
    return 2


def bad_counts(args) -> str | None:
    """The error for a non-positive ``--episodes`` / ``--max-steps`` / ``--workers`` (shared with
    ``pybullet_check.eval``), or None."""
    if args.episodes is not None and args.episodes < 1:
        return f"--episodes {args.episodes} is invalid; allowed: >= 1"
    if args.max_steps is not None and args.max_steps < 1:
        return f"--max-steps {args.max_steps} is invalid; allowed: >= 1"
    if getattr(args, "workers", 1) < 1:
        return f"--workers {args.workers} is invalid; allowed: >= 1"
    return None


def write_json(path: str | Path, doc: Any) -> None:
    """Write ``doc`` as strict JSON (NaN / inf as null, numpy values as numbers, indent 1) and
    say so on stderr."""
    Path(path).write_text(json.dumps(strict_json(doc), indent=1, default=json_default, allow_nan=False))
    print(f"wrote {path}", file=sys.stderr)


def json_default(o):
    """``json.dumps(default=...)`` for numpy scalars and arrays and paths (the one such helper); anything else is a
    TypeError (as ``json`` itself would raise)."""
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o)}")


def parse(config: type, argv: Sequence[str] | None, prog: str, description: str | None = None, default: Any = None):
    """Parse ``argv`` (None: ``sys.argv[1:]``) into the frozen dataclass ``config`` with tyro: one
    flag per field, named as the field with ``-`` for ``_``, its docstring the ``--help`` text; a
    bool field is one flag that sets it to the other value of its default (``no_progress: bool =
    False`` is ``--no-progress``, as argparse's ``store_true`` was). A command line tyro refuses
    (an unknown flag, a value of the wrong type, a missing required flag) exits with status 2 and
    one line ``error: ...`` naming the flag, not tyro's multi-line box."""
    import contextlib
    import io

    import tyro
    argv = sys.argv[1:] if argv is None else list(argv)
    buf = io.StringIO()
    try:
        with contextlib.redirect_stderr(buf):
            return tyro.cli(config, args=argv, prog=prog, description=description, default=default,
                            config=(tyro.conf.FlagCreatePairsOff,))
    except SystemExit as e:
        if e.code not in (0, None):
            print(f"error: {_one_line(buf.getvalue()) or 'bad command line'} (see {prog} --help)", file=sys.stderr)
            raise SystemExit(2) from None
        sys.stderr.write(buf.getvalue())
        raise


def parse_valid(config: type, argv: Sequence[str] | None, prog: str, description: str | None = None):
    """``parse``, then the config's ``validate()``: a value it refuses prints one line ``error: ...``
    and gives None (the command then exits with status 2)."""
    args = parse(config, argv, prog, description)
    try:
        return args.validate()
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return None


def _one_line(text: str) -> str:
    """The first paragraph of tyro's error box on one line, after its title."""
    title, body = "", []
    for raw in text.splitlines():
        s = raw.strip()
        if s.startswith("╭"):
            if body:
                break
            title = s.strip("╭╮─ ")
            continue
        inner = s.strip("│").strip()
        if s.startswith("╰") or (inner and set(inner) <= {"─"}) or (not inner and body):
            if body:
                break
            continue
        if inner:
            body.append(inner)
    msg = " ".join(body)
    if title and msg and not msg.lower().startswith(title.lower()):
        return f"{title}: {msg}"
    return msg or title
