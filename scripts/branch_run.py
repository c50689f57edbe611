"""Branch a run at one of its checkpoints: a new run folder that holds the run up to that point,
to be continued with ``python -m lstp_jax.train --resume DEST`` and a changed schedule flag.

    python scripts/branch_run.py RUN DEST --at-steps 2000000

DEST gets the newest checkpoint of RUN at or before ``--at-steps`` agent-steps, RUN's
``config.json``, ``command.txt`` (plus a line naming the branch), ``metrics.csv`` and
``curriculum.log`` cut at that checkpoint's update, and its ``imitation/`` records (the warm start).
RUN is not touched. Training is deterministic for a given seed on one kind of host, so a branch
resumed with the same flags repeats RUN; resumed with a schedule flag that acts only after the
branch point (``--final-kl-anneal``, which keeps the spec's KL target until its start), it is the run
that flag would have given from scratch, and RUN's own continuation is its paired control.
"""
from __future__ import annotations

import csv
import re
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lstp_jax import checkpoint  # noqa: E402
from lstp_jax.cli import parse  # noqa: E402
from lstp_jax.train import metrics_rows, run_files, write_metrics  # noqa: E402


@dataclass(frozen=True)
class BranchConfig:
    run: Annotated[str, tyro.conf.Positional]
    """the run folder to branch"""
    dest: Annotated[str, tyro.conf.Positional]
    """the new run folder (must not hold a run)"""
    at_steps: int
    """agent-steps: the branch starts from the newest checkpoint at or before this"""


def branch(run: str | Path, dest: str | Path, at_steps: int) -> Path:
    """Write the branch (see the module docstring); returns the checkpoint it starts from."""
    run, dest = Path(run), Path(dest)
    if not (run / "config.json").is_file():
        raise FileNotFoundError(f"{run}: not a run folder (no config.json)")
    if dest.exists() and run_files(dest):
        raise FileExistsError(f"{dest}: already holds a run ({', '.join(run_files(dest))}); choose another DEST")
    found = [ck for ck in checkpoint.complete_checkpoints(run) if checkpoint.read_meta(ck)["agent_steps"] <= at_steps]
    if not found:
        raise ValueError(f"{run}: no checkpoint at or before {at_steps} agent-steps")
    ck = found[-1]
    update = checkpoint.read_meta(ck)["update"]
    (dest / "checkpoints").mkdir(parents=True, exist_ok=True)
    shutil.copytree(ck, dest / "checkpoints" / ck.name)
    shutil.copy2(run / "config.json", dest / "config.json")
    if (run / "imitation").is_dir():
        shutil.copytree(run / "imitation", dest / "imitation")
    cmd = (run / "command.txt").read_text() if (run / "command.txt").is_file() else ""
    (dest / "command.txt").write_text(cmd + f"python scripts/branch_run.py {run} {dest} --at-steps {at_steps}"
                                            f"  # from {ck.name}\n")
    with open(run / "metrics.csv", newline="") as f:
        keys = tuple(next(csv.reader(f)))
    write_metrics(dest / "metrics.csv", metrics_rows(run / "metrics.csv", update), keys)
    if (run / "curriculum.log").is_file():  # the stage changes up to the branch point
        kept = [ln for ln in (run / "curriculum.log").read_text().splitlines()
                if not (m := re.search(r"at update (\d+)", ln)) or int(m.group(1)) <= update]
        (dest / "curriculum.log").write_text("".join(ln + "\n" for ln in kept))
    return ck


def main(argv: list[str] | None = None) -> None:
    cfg = parse(BranchConfig, argv, prog="python scripts/branch_run.py", description=__doc__.split("\n\n")[0])
    try:
        ck = branch(cfg.run, cfg.dest, cfg.at_steps)
    except (FileNotFoundError, FileExistsError, ValueError, checkpoint.CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2)
    meta = checkpoint.read_meta(ck)
    print(f"{cfg.dest}: {cfg.run} at update {meta['update']} ({meta['agent_steps']} agent-steps, stage "
          f"{meta['stage']}); continue with python -m lstp_jax.train --resume {cfg.dest} [flags]")


if __name__ == "__main__":
    main()
