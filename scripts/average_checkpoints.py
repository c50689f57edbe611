"""Average the policy parameters of a run's last K checkpoints into one checkpoint (a uniform
weight average of a training tail, "SWA"), which ``lstp_jax.evaluate`` and ``python -m export``
load like any other.

    python scripts/average_checkpoints.py RUN DEST [--last 5] [--windows 1]

All K checkpoints must come from one run (the same network, one lineage); the result is written
as ``DEST/checkpoints/step_<newest update>`` with the newest checkpoint's metadata plus
``averaged_from`` (the updates and parameter digests that went in). No runner state is written:
an average is for evaluation and shipping, not for ``--resume``. With ``--windows N`` it writes N
sliding averages into DEST, each of ``--last`` consecutive checkpoints, ending at each of the newest
N checkpoints: the averaged policy the run would have given had it stopped there
(``scripts/screen_tail.py DEST`` then screens them like a run's tail).
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lstp_jax import checkpoint  # noqa: E402
from lstp_jax.cli import parse  # noqa: E402


def tail_checkpoints(run: str | Path, last: int, skip: int = 0) -> list[Path]:
    """``checkpoint.tail`` with its error as this command line's (``--last``)."""
    try:
        return checkpoint.tail(run, last, skip)
    except checkpoint.CheckpointError as e:
        raise SystemExit(f"error: --last {last}: {e}")


def average(run: str | Path, dest: str | Path, last: int = 5, skip: int = 0) -> Path:
    """``checkpoint.average`` (the uniform weight average of ``last`` consecutive checkpoints of
    ``run``, ending ``skip`` before the newest) with its errors as this command line's."""
    cks = tail_checkpoints(run, last, skip)
    try:
        return checkpoint.average(cks, dest)
    except checkpoint.CheckpointError as e:
        raise SystemExit(f"error: {e}")


@dataclass(frozen=True)
class AverageConfig:
    """``python scripts/average_checkpoints.py RUN DEST``."""

    run: Annotated[str, tyro.conf.Positional]
    """run folder whose newest checkpoints are averaged"""
    dest: Annotated[str, tyro.conf.Positional]
    """folder to write the averaged checkpoint into (as DEST/checkpoints/step_N)"""
    last: int = 5
    """how many of the newest checkpoints go into the average"""
    windows: int = 1
    """how many sliding averages to write, ending at each of the newest ``windows`` checkpoints"""


def main(argv=None) -> int:
    args = parse(AverageConfig, argv, prog="python scripts/average_checkpoints.py",
                 description=__doc__.split("\n\n")[0])
    if not Path(args.run).is_dir():
        print(f"error: run folder {args.run!r} does not exist", file=sys.stderr)
        return 2
    if args.windows < 1:
        print(f"error: --windows {args.windows} is invalid; allowed: >= 1", file=sys.stderr)
        return 2
    for skip in range(args.windows - 1, -1, -1):  # oldest window first
        path = average(args.run, args.dest, args.last, skip)
        print(f"wrote {path} (average of {args.last} checkpoints of {args.run}, ending {skip} before the newest)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
