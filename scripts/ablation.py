"""The recipe's ablation table: each setting in which the pure-PPO recipe (``lstp-nav-ppo``)
departs from the spec's PPO set-up reverted on its own (one change per row), and the DAgger warm
start that ``lstp-nav`` adds to it, at the same budget and seeds, each run evaluated on the same
trials.

    python scripts/ablation.py --out runs/ablation [--rows recipe constant-lr paper-reward ...]
        [--total-steps 400000] [--seeds 0] [--episodes 200] [--eval-seed 3] [--json docs/ablation.json]
        [--init-params CKPT --stages multi-10-swap --protocol table2-orig --episodes 20]

Rows (``ROWS``; the first, ``recipe``, is the reference every other row is compared with):

* ``recipe``: ``python -m lstp_jax.train --recipe lstp-nav-ppo`` on the single-robot stages;
* ``constant-lr``: the spec's constant learning rate instead of the original code's KL-adaptive
  step size (``--ppo.no-kl-adaptive-lr``);
* ``paper-reward``: the paper's collision price -2 instead of -10 (``--reward-calibration paper``);
* ``episode-signal``: the curriculum advances on agent-episodes (restores counted) instead of
  whole agent-trials (``--curriculum-signal episodes``);
* ``no-stagger``: every environment re-draws its scene on the same step (``--no-stagger-resets``);
* ``16-envs``: the spec's 16 environments x 256-step rollouts instead of 128 x 32 (the same 4096
  samples per update);
* ``log-std-0``: the spec's initial log-std 0 instead of -1 (``--init-log-std 0``);
* ``dagger``: adds the planner expert's DAgger warm start (``--warm-start dagger``: recipe
  ``lstp-nav``; its imitation is not counted in ``--total-steps``).
* ``clearance-0.1``, ``clearance-0.3``: candidates, not reversions: the proximity term's weight
  (SPEC §5: 0.03 per step, ``--proximity-coef``) at 0.1 or 0.3, so that side clearance is priced
  before contact (docs/training-log.md, attempt 20: 88 % of the recipe's obstacle collisions are
  side swipes at > 0.8 m/s).
* ``collision-20``, ``gamma-0.995``: candidates: the collision priced at -20 instead of the
  recipe's -10 (``--r-collision``; the one setting whose reversion replicated, -19.8 SR points
  for -2); the discount 0.995 instead of 0.99 (``--ppo.gamma``), a 13 s horizon at 15 Hz for
  the long detours where the recipe's traps are (docs/training-log.md, session 11's anatomy).
* ``collision-20-time-0.05``: one change against ``collision-20`` (not against ``recipe``): a
  time price of 0.05 per step (``--time-coef``), so that the robots that freeze at -20 pay for it.
* ``corridor-0.1``: a candidate: the swept-corridor price (``--corridor-coef 0.1``,
  ``reward.corridor_penalty``), a price on side clearance that depends on the motion.

Each run trains with ``lstp_jax.train.train`` into ``OUT/ROW-sSEED`` on ``--stages`` (default the
curriculum's single-robot stages: at this budget a run would not reach the multi-robot stage) and
is resumed, not retrained, when the folder already holds it. Its final checkpoint is evaluated on
``--protocol`` (default ``table1``), ``--episodes`` trials of evaluation seed ``--eval-seed``
(default 3, a selection seed: the README's tables use seed 0). Prints a markdown table (SR / CR /
TR %, the SR's 95 % Wilson interval, the SR difference to ``recipe``, the final rolling
curriculum signal and the wall time of the run) and ``--json`` writes it.

A benchmark-like command, not a test: a 400 k agent-step row takes ~6 min alone on the 2-core CPU
of the development machine (``dagger`` ~10 min more for its imitation).
"""
from __future__ import annotations

import csv
import dataclasses
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lstp_jax import checkpoint  # noqa: E402
from lstp_jax import train as T  # noqa: E402
from lstp_jax.cli import code_version, parse_valid, write_json  # noqa: E402
from lstp_jax.metrics import wilson_interval  # noqa: E402
from lstp_jax.protocols import PROTOCOLS  # noqa: E402


def _ppo(**kw):
    return lambda c: dataclasses.replace(c, ppo=dataclasses.replace(c.ppo, **kw))


def _set(**kw):
    return lambda c: dataclasses.replace(c, **kw)


ROWS: dict[str, tuple[str, object]] = {
    "recipe": ("the lstp-nav-ppo recipe", _set()),
    "constant-lr": ("constant learning rate (spec) instead of KL-adaptive", _ppo(kl_adaptive_lr=False)),
    "paper-reward": ("collision -2 (paper) instead of -10", _set(reward_calibration="paper")),
    "episode-signal": ("curriculum on agent-episodes instead of agent-trials", _set(curriculum_signal="episodes")),
    "no-stagger": ("all scene re-draws on the same step", _set(stagger_resets=False)),
    "16-envs": ("16 envs x 256 steps (spec) instead of 128 x 32", lambda c: dataclasses.replace(
        c, num_envs=16, ppo=dataclasses.replace(c.ppo, rollout_len=256))),
    "log-std-0": ("initial log-std 0 (spec) instead of -1", _set(init_log_std=0.0)),
    "dagger": ("+ the planner expert's DAgger warm start", _set(warm_start="dagger")),
    "clearance-0.1": ("proximity term 0.1 per step instead of 0.03", _set(proximity_coef=0.1)),
    "clearance-0.3": ("proximity term 0.3 per step instead of 0.03", _set(proximity_coef=0.3)),
    "collision-20": ("collision -20 instead of -10", _set(r_collision=-20.0)),
    "corridor-0.1": ("swept-corridor price up to 0.1 per step (margin 0.1 m, 1 s)", _set(corridor_coef=0.1)),
    "collision-20-time-0.05": ("collision -20 and a time price of 0.05 per step", _set(r_collision=-20.0, time_coef=0.05)),
    "gamma-0.995": ("discount 0.995 (13 s at 15 Hz) instead of 0.99 (6.7 s)", _ppo(gamma=0.995)),
}
"""Row name -> (what it changes against ``recipe``, a ``TrainConfig -> TrainConfig`` change)."""


@dataclass(frozen=True)
class AblationConfig:
    """``python scripts/ablation.py``: every field is a flag."""

    out: str = "runs/ablation"
    """folder of the runs (one sub-folder per row and seed)"""
    rows: tuple[str, ...] = tuple(ROWS)
    """rows to run (``recipe`` is always run: it is the reference)"""
    total_steps: int = 400_000
    """agent-steps per run"""
    stages: tuple[str, ...] = ("single-5", "single-15", "single-30")
    """curriculum of every run"""
    seeds: tuple[int, ...] = (0,)
    """training seeds (each row runs once per seed)"""
    init_params: Optional[str] = None
    """start every run from this policy (a run or checkpoint folder, ``--init-params`` of the
    trainer) instead of a random network: e.g. one trained policy and ``--stages multi-10-swap``
    for rows that differ only in the multi-robot stage"""
    protocol: str = "table1"
    episodes: int = 200
    """evaluation episodes per run (table1: one trial each)"""
    eval_seed: int = 3
    """evaluation seed (a selection seed; the README's tables use 0)"""
    json: Optional[str] = None
    """write the table as JSON"""
    progress: bool = False
    """training progress bars"""

    def validate(self) -> "AblationConfig":
        bad = [r for r in self.rows if r not in ROWS]
        if bad:
            raise ValueError(f"--rows {bad} unknown; allowed: {', '.join(ROWS)}")
        if self.total_steps < 1 or self.episodes < 1 or not self.seeds:
            raise ValueError("--total-steps and --episodes must be >= 1 and --seeds not empty")
        if self.protocol not in PROTOCOLS:
            raise ValueError(f"--protocol {self.protocol!r} unknown; allowed: {', '.join(PROTOCOLS)}")
        return self


def row_config(name: str, cfg: AblationConfig, seed: int) -> T.TrainConfig:
    """The ``TrainConfig`` of one row and seed."""
    base = dataclasses.replace(T.TrainConfig(), **T.RECIPES["lstp-nav-ppo"], recipe="lstp-nav-ppo")
    base = dataclasses.replace(base, stages=tuple(cfg.stages), preset=cfg.stages[0], total_steps=cfg.total_steps,
                               seed=seed, out=str(Path(cfg.out) / f"{name}-s{seed}"), keep_checkpoints=1,
                               progress=cfg.progress, tensorboard=False, init_params=cfg.init_params)
    return ROWS[name][1](base).validate()


def train_row(tc: T.TrainConfig) -> tuple[Path, float]:
    """Train (or resume, or reuse) one run; returns its folder and the wall time spent now."""
    run = Path(tc.out)
    t0 = time.time()
    if (run / "config.json").exists() and checkpoint.complete_checkpoints(run):
        meta = checkpoint.read_meta(checkpoint.latest(run))
        if meta["agent_steps"] < tc.total_steps:
            T.train(dataclasses.replace(tc, resume=str(run)))
    else:
        T.train(dataclasses.replace(tc, overwrite=True))
    return run, time.time() - t0


def final_rolling_sr(run: Path) -> float:
    """The last update's rolling curriculum signal (agent-trials or agent-episodes, as the row trains)."""
    rows = list(csv.DictReader(open(run / "metrics.csv")))
    return float(rows[-1]["rolling_SR"]) if rows else math.nan


def run(cfg: AblationConfig) -> dict:
    from lstp_jax.evaluate import evaluate_policy
    cfg = cfg.validate()
    names = ["recipe"] + [r for r in cfg.rows if r != "recipe"]
    results = []
    for name in names:
        for seed in cfg.seeds:
            tc = row_config(name, cfg, seed)
            print(f"== {name} (seed {seed}): {ROWS[name][0]}", flush=True)
            folder, wall = train_row(tc)
            meta = checkpoint.read_meta(checkpoint.latest(folder))
            ev = evaluate_policy(str(folder), cfg.protocol, cfg.episodes, cfg.eval_seed, with_records=False)
            n = int(ev["trials"])  # the summary's SR / CR / TR are percentages
            lo, hi = (100 * x for x in wilson_interval(round(ev["SR"] * n / 100), n))
            results.append({"row": name, "change": ROWS[name][0], "seed": seed, "run": str(folder),
                            "agent_steps": int(meta["agent_steps"]), "stage": meta["stage"],
                            "train_wall_s": float(meta.get("wall_s", wall)), "rolling_SR_train": final_rolling_sr(folder),
                            "trials": n, "SR": ev["SR"], "CR": ev["CR"], "TR": ev["TR"], "SR_lo": lo, "SR_hi": hi})
            print(f"   {cfg.protocol} SR {ev['SR']:.1f} CR {ev['CR']:.1f} ({n} trials)", flush=True)
    ref = {r["seed"]: r["SR"] for r in results if r["row"] == "recipe"}
    for r in results:
        r["dSR_points"] = r["SR"] - ref[r["seed"]]
    return {"config": dataclasses.asdict(cfg), "code": code_version(), "rows": results}


def markdown(doc: dict) -> str:
    c = doc["config"]
    lines = [f"{c['protocol']}, {c['episodes']} trials of evaluation seed {c['eval_seed']}; "
             f"{c['total_steps']:,} agent-steps per run on {' -> '.join(c['stages'])}",
             "", "| row | change against the recipe | seed | SR % [95 % CI] | CR % | TR % | SR - recipe (points) "
             "| final rolling curriculum SR | stage reached | train wall s |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in doc["rows"]:
        lines.append(f"| {r['row']} | {r['change']} | {r['seed']} | {r['SR']:.1f} [{r['SR_lo']:.1f}, "
                     f"{r['SR_hi']:.1f}] | {r['CR']:.1f} | {r['TR']:.1f} | {r['dSR_points']:+.1f} | "
                     f"{r['rolling_SR_train']:.2f} | {r['stage']} | {r['train_wall_s']:.0f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    args = parse_valid(AblationConfig, argv, prog="python scripts/ablation.py", description=__doc__.split("\n\n")[0])
    if args is None:
        return 2
    doc = run(args)
    print(markdown(doc))
    if args.json:
        write_json(args.json, doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
