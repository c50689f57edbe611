"""Copy a run's newest checkpoint (policy parameters + metadata) and its records into a folder
that ``lstp_jax.checkpoint.load`` and ``python -m export`` read, for shipping in the repository.

    python scripts/ship_checkpoint.py runs/lstp checkpoints/lstp [--update N]

``--update N`` ships the run's checkpoint of update N instead of the newest (a checkpoint
selected on an evaluation while the run went on); TRAINING.md then says so.

Copies ``params/`` and the metadata (as ``meta.json``: the flat layout of every shipped checkpoint) of the
newest checkpoint, plus the run's ``config.json``,
``metrics.csv``, ``command.txt`` and ``curriculum.log``, and writes ``TRAINING.md`` with the
commands, the wall-clock time, agent-steps, throughput and the machine. The full runner state
(for ``--resume``) stays in the run folder: it is large and not needed to use the policy.
"""
from __future__ import annotations

import dataclasses
import json
import shutil
import sys
from pathlib import Path
from typing import Annotated, Optional

import tyro

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lstp_jax import checkpoint  # noqa: E402
from lstp_jax.cli import parse  # noqa: E402
from lstp_jax.config import RewardConfig  # noqa: E402
from lstp_jax.ppo import PPOConfig  # noqa: E402
from lstp_jax.train import METRIC_KEYS, REWARD_OVERRIDES, TEACHER_KEYS, metrics_rows, write_metrics  # noqa: E402


def ship(run: Path, dest: Path, update: int | None = None) -> Path:
    newest = checkpoint.latest(run)
    if update is None:
        ck = newest
    else:
        ck = run / "checkpoints" / f"step_{update:09d}"
        if not ck.is_dir():
            raise SystemExit(f"error: {ck} does not exist (checkpoints there: "
                             f"{sorted(p.name for p in (run / 'checkpoints').glob('step_*'))})")
    meta = checkpoint.read_meta(ck)
    later = checkpoint.read_meta(newest)["update"]
    if dest.exists():
        shutil.rmtree(dest)
    dest.mkdir(parents=True)
    shutil.copytree(ck / "params", dest / "params")
    (dest / "meta.json").write_text(json.dumps(meta, indent=2, sort_keys=True))
    for name in ("config.json", "command.txt", "curriculum.log"):
        if (run / name).is_file():
            shutil.copy(run / name, dest / name)
    rows = copy_metrics(run / "metrics.csv", dest / "metrics.csv", meta["update"])
    last = rows[-20:]
    mean = lambda k: sum(float(r[k]) for r in last) / max(1, len(last))
    sps = [float(r["steps_per_s"]) for r in rows[1:]] or [0.0]
    cmds = (run / "command.txt").read_text().strip().splitlines() if (run / "command.txt").is_file() else []
    tc = meta["train_config"]
    # a warm start (--init-params): the source run's commands come first, its records beside ours
    lineage, src, sources = [], tc.get("init_params"), []
    while src:
        src_run = Path(src)
        src_run = src_run if (src_run / "command.txt").is_file() else src_run.parent.parent
        if not (src_run / "command.txt").is_file():
            lineage.insert(0, f"# (warm start from {src}: its commands are not on this machine)")
            break
        lineage[:0] = (src_run / "command.txt").read_text().strip().splitlines()
        src_ck = Path(src) if checkpoint.is_checkpoint(src) else checkpoint.latest(src_run)
        src_meta = checkpoint.read_meta(src_ck)
        sources.insert(0, (src_ck, src_meta))
        if (src_run / "metrics.csv").is_file():
            copy_metrics(src_run / "metrics.csv", dest / f"warm_start_{src_run.name}_metrics.csv", src_meta["update"])
        for name in ("curriculum.log", "config.json"):
            if (src_run / name).is_file():
                shutil.copy(src_run / name, dest / f"warm_start_{src_run.name}_{name}")
        src = load_config_field(src_run, "init_params")
    if tc.get("warm_start") == "dagger" and (run / "imitation").is_dir():
        # the recipe's DAgger clone, made by the same command into RUN/imitation before PPO started
        im_ck = checkpoint.latest(run / "imitation")
        sources.append((im_ck, checkpoint.read_meta(im_ck)))
        for name in ("metrics.csv", "imitation.json"):
            if (run / "imitation" / name).is_file():
                shutil.copy(run / "imitation" / name, dest / f"warm_start_imitation_{name}")
    src_text = ", ".join(f"{c} at update {m['update']}" for c, m in sources)
    extra = []
    ppo = tc.get("ppo", {})
    if tc.get("init_log_std", 0.0) != 0.0:
        extra.append(f"initial log-std {tc['init_log_std']} (spec 0)")
    if tc.get("replay_len", 300) != 300:
        extra.append(f"replay buffer {tc['replay_len']} steps (spec 300)")
    spec_ppo = dataclasses.asdict(PPOConfig())
    for k, v in ppo.items():
        if k in spec_ppo and v != spec_ppo[k] and k != "total_updates_for_anneal":
            extra.append(f"ppo.{k} {v} (spec {spec_ppo[k]})")
    for k, spec_v, what in (("reward_calibration", "paper", "reward calibration"),
                            ("curriculum_signal", "episodes", "curriculum signal"),
                            ("stagger_resets", False, "staggered scene re-draws"),
                            ("compute_dtype", "float32", "matmul dtype"),
                            ("range_encoding", "linear", "scan encoding"), ("stall_input", False, "stall clock input"),
                            ("frame_stride", 1, "frame stride"), ("recipe", None, "recipe")):
        if k in tc and tc[k] != spec_v:
            extra.append(f"{what} {tc[k]}" + (f" (spec {spec_v})" if spec_v is not None else ""))
    for k, what in REWARD_OVERRIDES.items():
        if tc.get(k) is not None:  # a reward override on top of the calibration (--r-collision, ...)
            extra.append(f"{what} {tc[k]} (--{k.replace('_', '-')})")
    if tc.get("goal_progress") not in (None, RewardConfig.progress):
        extra.append(f"progress measured on {tc['goal_progress']} (--goal-progress; spec {RewardConfig.progress})")
    if tuple(tc["stages"]) != ("single-5", "single-30", "multi-10"):
        extra.append(f"curriculum stages {' -> '.join(tc['stages'])} (spec single-5 -> single-30 -> multi-10)")
    text = [
        f"# {dest.name}: {meta['policy']} ({tc['reward']} reward)", "",
        "Produced by the project's own training command (then `--resume`d or warm-started with "
        "`--init-params` where listed; the warm-start sources' metrics are the `warm_start_*` files), in order:", "",
        "```", *lineage, *cmds, "```", "",
        f"- checkpoint: update {meta['update']}, {meta['agent_steps']:,} agent-steps, stage `{meta['stage']}` "
        f"(curriculum {' -> '.join(tc['stages'])})" + (
            f"; selected from a run that went on to update {later} (the commands after the first one; "
            f"why this update: docs/training-log.md)" if later > meta["update"] else ""),
        *([f"- with its warm-start source(s) ({src_text}): "
           f"{meta['agent_steps'] + sum(m['agent_steps'] for _, m in sources):,} agent-steps and "
           f"{(meta['wall_s'] + sum(m['wall_s'] for _, m in sources)) / 60:.1f} min of training in all"]
          if sources else []),
        f"- wall-clock: {meta['wall_s'] / 60:.1f} min; median end-to-end throughput "
        f"{sorted(sps)[len(sps) // 2]:,.0f} agent-steps/s",
        f"- machine: {meta['machine']} (shared with other jobs: see docs/training-log.md)",
        f"- training settings of the last command differing from the spec: control rate {tc['control_hz']} Hz "
        f"(spec 60 Hz), T_max {tc['max_steps']} steps (same 41.7 s), {tc['num_envs']} envs "
        f"(single-agent stages) / {tc['num_envs_multi']} (multi-agent)" + "".join(f"; {x}" for x in extra),
        f"- last 20 updates (training rollouts): SR {mean('SR'):.3f}, CR {mean('CR'):.3f}, "
        f"return {mean('return'):.2f}",
        "", "Load with `lstp_jax.checkpoint.load(\"" + str(dest) + "\")`; export with "
        f"`python -m export {dest} --out DIR`.",
    ]
    (dest / "TRAINING.md").write_text("\n".join(text) + "\n")
    checkpoint.load(dest)  # it must load
    return dest


def copy_metrics(src: Path, dst: Path, update: int) -> list[dict]:
    """Copy a run's metrics CSV up to (and including) ``update``: the rows that produced the
    shipped checkpoint, not those of a run that went on. Returns those rows."""
    rows = metrics_rows(src, update)
    write_metrics(dst, rows, METRIC_KEYS + tuple(k for k in TEACHER_KEYS if rows and k in rows[0]))
    return rows


def load_config_field(run: Path, name: str):
    """A field of a run folder's saved training config (None if absent)."""
    p = run / "config.json"
    return json.loads(p.read_text())["train"].get(name) if p.is_file() else None


@dataclasses.dataclass(frozen=True)
class ShipConfig:
    """``python scripts/ship_checkpoint.py RUN DEST``: every field is a flag."""

    run: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="RUN")]
    """the run folder (as lstp_jax.train writes it)"""
    dest: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="DEST")]
    """the folder to ship to (e.g. checkpoints/NAME)"""
    update: Optional[int] = None
    """ship this update's checkpoint (None: the newest)"""


def main(argv=None) -> int:
    a = parse(ShipConfig, argv, prog="python scripts/ship_checkpoint.py", description=__doc__.split("\n\n")[0])
    print(ship(a.run, a.dest, a.update))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
