"""Copy a run's newest checkpoint (policy parameters + metadata) and its records into a folder
that ``lstp_jax.checkpoint.load`` and ``python -m export`` read, for shipping in the repository.

    python scripts/ship_checkpoint.py runs/lstp checkpoints/lstp

Copies ``params/`` and ``meta.json`` of the newest checkpoint, plus the run's ``config.json``,
``metrics.csv``, ``command.txt`` and ``curriculum.log``, and writes ``TRAINING.md`` with the
commands, the wall-clock time, agent-steps, throughput and the machine. The full runner state
(for ``--resume``) stays in the run folder: it is large and not needed to use the policy.
"""
from __future__ import annotations

import csv
import json
import shutil
import sys
from pathlib import Path

from lstp_jax import checkpoint


def ship(run: Path, dest: Path) -> Path:
    ck = checkpoint.latest(run)
    meta = checkpoint.read_meta(ck)
    if dest.exists():
        shutil.rmtree(dest)
    dest.mkdir(parents=True)
    shutil.copytree(ck / "params", dest / "params")
    shutil.copy(ck / "meta.json", dest / "meta.json")
    for name in ("config.json", "metrics.csv", "command.txt", "curriculum.log"):
        if (run / name).is_file():
            shutil.copy(run / name, dest / name)
    rows = list(csv.DictReader(open(run / "metrics.csv")))
    rows = [r for r in rows if int(float(r["update"])) <= meta["update"]]
    last = rows[-20:]
    mean = lambda k: sum(float(r[k]) for r in last) / max(1, len(last))
    sps = [float(r["steps_per_s"]) for r in rows[1:]] or [0.0]
    cmds = (run / "command.txt").read_text().strip().splitlines() if (run / "command.txt").is_file() else []
    tc = meta["train_config"]
    text = [
        f"# {dest.name}: {meta['policy']} ({tc['reward']} reward)", "",
        f"Produced by the project's own training command (then `--resume`d where listed), in order:", "",
        "```", *cmds, "```", "",
        f"- checkpoint: update {meta['update']}, {meta['agent_steps']:,} agent-steps, stage `{meta['stage']}` "
        f"(curriculum {' -> '.join(tc['stages'])})",
        f"- wall-clock: {meta['wall_s'] / 60:.1f} min; median end-to-end throughput "
        f"{sorted(sps)[len(sps) // 2]:,.0f} agent-steps/s",
        f"- machine: {meta['machine']} (shared with other jobs: see docs/training-log.md)",
        f"- training settings differing from the spec: control rate {tc['control_hz']} Hz "
        f"(spec 60 Hz), T_max {tc['max_steps']} steps (same 41.7 s), {tc['num_envs']} envs "
        f"(single-agent stages) / {tc['num_envs_multi']} (multi-agent)",
        f"- last 20 updates (training rollouts): SR {mean('SR'):.3f}, CR {mean('CR'):.3f}, "
        f"return {mean('return'):.2f}",
        "", "Load with `lstp_jax.checkpoint.load(\"" + str(dest) + "\")`; export with "
        f"`python -m export {dest} --out DIR`.",
    ]
    (dest / "TRAINING.md").write_text("\n".join(text) + "\n")
    checkpoint.load(dest)  # it must load
    return dest


if __name__ == "__main__":
    print(ship(Path(sys.argv[1]), Path(sys.argv[2])))
