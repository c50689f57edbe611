"""``python -m export CKPT --out DIR``: checkpoint -> DIR/weights.npz + DIR/policy.json (SPEC §11).

The checkpoint (a run folder, for its newest checkpoint, or one checkpoint folder) is read with
``lstp_jax.checkpoint.load(CKPT)`` (attributes ``policy``, ``params``, ``config``, ``meta``,
``net_kwargs``); the real work is ``export.export_policy``. Exit status 2 with a one-line error
for a checkpoint that does not load or does not fit its network.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro

from lstp_jax.cli import parse


@dataclass(frozen=True)
class ExportConfig:
    """``python -m export``: the checkpoint and where to write."""

    checkpoint: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="CKPT")]
    """checkpoint path (as written by lstp_jax.train)"""
    out: Path
    """output directory"""


def main(argv: list[str] | None = None) -> int:
    args = parse(ExportConfig, argv, prog="python -m export", description=__doc__.splitlines()[0])

    from export import export_policy
    from lstp_jax.checkpoint import load

    try:
        loaded = load(args.checkpoint)
    except (OSError, ValueError, RuntimeError) as e:  # CheckpointError is a RuntimeError
        print(f"error: cannot load checkpoint {args.checkpoint}: {e}", file=sys.stderr)
        return 2
    try:
        out = export_policy(loaded.policy, loaded.params, loaded.config, args.out, dict(loaded.meta),
                            net_kwargs=getattr(loaded, "net_kwargs", None))
    except ValueError as e:
        print(f"error: cannot export {args.checkpoint}: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # --out is a file, not writable, ...
        print(f"error: --out {args.out}: cannot write there ({e.strerror or e})", file=sys.stderr)
        return 2
    print(f"exported {loaded.policy} policy (step {loaded.meta.get('step')}) to {out}/"
          f"{{weights.npz,policy.json}}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
