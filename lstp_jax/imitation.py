"""``python -m lstp_jax.imitation``: behaviour cloning + DAgger of a policy network from the planner
expert (``lstp_jax.expert``), a warm start for PPO.

::

    python -m lstp_jax.imitation --out runs/bc [--iterations 4] [--episodes 48] [--stages single-5 single-15 single-30]
    python -m lstp_jax.train --recipe lstp-nav --init-params runs/bc ...      # PPO from the cloned policy
    python -m lstp_jax.evaluate runs/bc --protocol table1                      # the cloned policy itself

Each DAgger iteration i = 0 .. iterations-1:

1. draws ``episodes`` random scenes, spread evenly over the single-robot ``stages`` (their
   obstacles padded to one slot count, so one compiled rollout serves every stage), and plans the
   expert's cost fields for them on the host;
2. rolls them out in ``NavEnv`` in evaluation mode (one trial per scene: an agent that arrives or
   collides stops; at most ``rollout_steps`` steps) at the environment settings of the ``lstp-nav``
   recipe (15 Hz, its reward calibration), each step and scene driving with the expert's command with
   probability beta_i = beta0 * beta_decay^i and with the policy's deterministic mean otherwise
   (beta_0 = 1: iteration 0 is plain behaviour cloning);
3. labels every state visited while the agent was active with the expert's command in the policy's
   action space, ``dynamics.action_from_command(cmd, v_max, w_max, eps=label_eps)`` (the inverse of
   the tanh map, the commands held ``label_eps`` inside the open range so a stop or a full turn is a
   finite target: |a| <= atanh(1 - label_eps)), and the Monte Carlo discounted return (``gamma``) of
   the environment's reward from that state to the end of the trial;
4. adds them to the aggregated data set (the newest ``max_samples`` kept) and fits the network for
   ``updates`` Adam steps on mini-batches of ``batch_size``: mean squared error of the actor's mean
   against the labels, plus ``value_coef`` times the squared error of the critic against the returns
   (so PPO's value starts near the returns of the expert-like policy; ``value_coef 0`` fits the actor
   alone). The learned log-std is not fitted (PPO's ``--init-log-std`` sets it);
5. saves a checkpoint (``lstp_jax.checkpoint.save``, update = iteration + 1, parameters only, no
   runner) whose metadata carries the policy name, network kwargs and the environment config of the
   last stage as training writes them, so ``lstp_jax.checkpoint.load``, ``python -m lstp_jax.evaluate``
   and ``python -m lstp_jax.train --init-params`` read it like a training run's.

With ``--multi-stage NAME`` (e.g. ``multi-10-swap``, and ``--expert.robots orca``) each iteration
also rolls out ``--multi-episodes`` scenes of that multi-robot world with the expert that avoids
the other robots (``lstp_jax.expert.social_command``: the planner's carrot as NH-ORCA's preferred
velocity, passing on the right), mixed with the policy by the same beta, and labels every robot's
active steps; the metrics' SR / CR / TR are then over all agent-trials of the iteration.

The run folder also gets ``imitation.json`` (the config), ``command.txt`` and ``metrics.csv`` (one
row per iteration). Deterministic for a ``--seed`` on one machine.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import platform
import shlex
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from . import checkpoint as ckpt_mod
from .cli import parse_valid
from .config import PRESETS, SINGLE_ROBOT_STAGES, Config
from .dynamics import action_from_command, command_from_action
from .expert import ExpertConfig, ExpertField, control_config, make_expert, plan_fields, sample_scenes
from .networks import POLICIES, RANGE_ENCODINGS, init_params, make_network, network_kwargs, state_dim
from .ppo import flat_inputs
from .types import Obstacles, Scene


@dataclass(frozen=True)
class ImitationConfig:
    """``python -m lstp_jax.imitation``: every field is a flag."""

    out: str = "runs/bc"
    """run folder (checkpoints/, metrics.csv, imitation.json, command.txt)"""
    policy: Literal["lstp", "gru", "linear", "cnn"] = "lstp"
    """network (SPEC §7)"""
    net_hidden: int = 256
    """hidden size of the encoder (SPEC: 256; ignored by cnn)"""
    stages: tuple[str, ...] = ("single-5", "single-15", "single-30")
    """single-robot worlds the scenes are drawn from (evenly)"""
    multi_stage: Optional[str] = None
    """a multi-robot world whose scenes are rolled out too, every robot labelled (e.g.
    ``multi-10-swap``; needs ``--expert.robots orca``, the expert that avoids the other robots); None:
    single-robot scenes only"""
    multi_episodes: int = 16
    """scenes of ``--multi-stage`` per iteration (each with that world's robots)"""
    iterations: int = 4
    """DAgger iterations (iteration 0 with beta0 = 1 is behaviour cloning)"""
    episodes: int = 48
    """scenes rolled out per iteration"""
    beta0: float = 1.0
    """probability of the expert's command at each step of iteration 0"""
    beta_decay: float = 0.5
    """beta_i = beta0 * beta_decay^i"""
    rollout_steps: int = 400
    """step cap of one rollout (<= --max-steps)"""
    updates: int = 400
    """Adam steps per iteration on the aggregated data"""
    batch_size: int = 256
    lr: float = 3e-4
    max_grad_norm: float = 1.0
    value_coef: float = 0.1
    """weight of the critic's regression on the Monte Carlo returns (0: actor only)"""
    gamma: float = 0.99
    """discount of the Monte Carlo returns (PPO's)"""
    label_eps: float = 0.02
    """commands are held this fraction inside their range before the inverse tanh"""
    max_samples: int = 200_000
    """aggregated data set size cap (the newest samples kept)"""
    control_hz: float = 15.0
    """control rate (the lstp-nav recipe's)"""
    max_steps: int = 625
    """episode limit of the environment config written to the checkpoint (lstp-nav: 625)"""
    frame_stride: int = 1
    """control steps between the stacked LiDAR frames (``LidarConfig.frame_stride``; SPEC: 1)"""
    range_encoding: str = "linear"
    """how the network reads its scan ranges (``networks.encode_ranges``; SPEC: linear)"""
    stall_input: bool = False
    """the network's fifth state input, the stall clock (``lstp_jax.train --stall-input``)"""
    seed: int = 0
    keep_checkpoints: int = 3
    """checkpoints kept (0: all)"""
    overwrite: bool = False
    """start afresh in an --out folder that already holds a run (deletes its run files)"""
    no_progress: bool = False
    """no progress bar"""
    expert: ExpertConfig = field(default_factory=ExpertConfig)

    def validate(self) -> "ImitationConfig":
        def need(ok, name, v, allowed):
            if not ok:
                raise ValueError(f"--{name.replace('_', '-')} = {v!r} is invalid; allowed: {allowed}")
        singles = SINGLE_ROBOT_STAGES
        need(self.policy in POLICIES, "policy", self.policy, ", ".join(POLICIES))
        need(self.net_hidden >= 4 and self.net_hidden % 4 == 0, "net_hidden", self.net_hidden,
             "a multiple of 4 (attention heads) >= 4")
        need(len(self.stages) >= 1, "stages", self.stages, "one or more of " + ", ".join(singles))
        for s in self.stages:
            need(s in singles, "stages", s, ", ".join(singles))
        if self.multi_stage is not None:
            multis = [k for k, v in PRESETS.items() if v.world.num_agents > 1]
            need(self.multi_stage in multis, "multi_stage", self.multi_stage, ", ".join(multis))
            need(self.expert.robots == "orca", "expert.robots", self.expert.robots,
                 "orca with --multi-stage (the single-robot expert drives the robots into each other)")
            need(self.multi_episodes >= 1, "multi_episodes", self.multi_episodes, ">= 1")
        need(self.iterations >= 1, "iterations", self.iterations, ">= 1")
        need(self.episodes >= len(self.stages), "episodes", self.episodes, f">= the number of stages ({len(self.stages)})")
        need(math.isfinite(self.beta0) and 0 <= self.beta0 <= 1, "beta0", self.beta0, "[0, 1]")
        need(math.isfinite(self.beta_decay) and 0 <= self.beta_decay <= 1, "beta_decay", self.beta_decay, "[0, 1]")
        need(self.max_steps >= 1, "max_steps", self.max_steps, ">= 1")
        need(isinstance(self.frame_stride, int) and self.frame_stride >= 1, "frame_stride", self.frame_stride,
             "an integer >= 1 (1: consecutive scans)")
        need(self.range_encoding in RANGE_ENCODINGS, "range_encoding", self.range_encoding,
             ", ".join(RANGE_ENCODINGS))
        need(1 <= self.rollout_steps <= self.max_steps, "rollout_steps", self.rollout_steps,
             f"[1, --max-steps {self.max_steps}]")
        need(self.updates >= 1, "updates", self.updates, ">= 1")
        need(self.batch_size >= 1, "batch_size", self.batch_size, ">= 1")
        need(math.isfinite(self.lr) and self.lr > 0, "lr", self.lr, "> 0")
        need(math.isfinite(self.max_grad_norm) and self.max_grad_norm > 0, "max_grad_norm", self.max_grad_norm, "> 0")
        need(math.isfinite(self.value_coef) and self.value_coef >= 0, "value_coef", self.value_coef, ">= 0")
        need(math.isfinite(self.gamma) and 0 <= self.gamma < 1, "gamma", self.gamma, "[0, 1)")
        need(math.isfinite(self.label_eps) and 0 < self.label_eps < 0.5, "label_eps", self.label_eps, "(0, 0.5)")
        need(self.max_samples >= self.batch_size, "max_samples", self.max_samples, f">= --batch-size {self.batch_size}")
        need(math.isfinite(self.control_hz) and self.control_hz > 0, "control_hz", self.control_hz, "> 0 Hz")
        need(self.keep_checkpoints >= 0, "keep_checkpoints", self.keep_checkpoints, ">= 0")
        self.expert.validate()
        return self

    def env_config(self, stage: str) -> Config:
        """The training environment config of ``stage`` (the lstp-nav recipe's, at this rate)."""
        return control_config(stage, self.control_hz, self.max_steps, self.frame_stride)

    def net_kwargs(self) -> dict:
        kw = network_kwargs(self.env_config(self.stages[-1]), self.range_encoding, self.stall_input)
        if self.policy != "cnn":
            kw["hidden"] = self.net_hidden
        return kw

    def beta(self, i: int) -> float:
        return float(self.beta0 * self.beta_decay ** i)


RUN_FILES = ("checkpoints", "metrics.csv", "imitation.json", "command.txt")
"""What ``imitate`` writes into its run folder (and ``--overwrite`` deletes)."""

METRIC_KEYS = ("update", "beta", "episodes", "samples", "dataset", "expert_frac", "SR", "CR", "TR",
               "loss_start", "loss", "loss_actor", "loss_value", "wall_s")


# -- data collection ---------------------------------------------------------------------------

def pad_obstacles(obs: Obstacles, m: int) -> Obstacles:
    """``obs`` (leading batch axis) with invalid slots appended up to ``m`` obstacles."""
    k = m - obs.shape.shape[-1]
    if k <= 0:
        return obs

    def pad(x):
        return jnp.concatenate([x, jnp.zeros(x.shape[:1] + (k,) + x.shape[2:], x.dtype)], 1)
    return jax.tree.map(pad, obs)


def draw_scenes(cfg: ImitationConfig, key: jax.Array, n: int) -> Scene:
    """``n`` scenes spread evenly over the stages (stage j gets scenes j, j + S, ...), obstacles padded
    to the largest count."""
    m = max(PRESETS[s].world.num_obstacles for s in cfg.stages)
    per = [len(range(j, n, len(cfg.stages))) for j in range(len(cfg.stages))]
    parts = []
    for j, (s, c) in enumerate(zip(cfg.stages, per)):
        sc = sample_scenes(cfg.env_config(s), jax.random.fold_in(key, j), c)
        parts.append(sc.replace(obstacles=pad_obstacles(sc.obstacles, m)))
    order = np.argsort(np.concatenate([np.arange(j, n, len(cfg.stages)) for j in range(len(cfg.stages))]), kind="stable")
    allsc = jax.tree.map(lambda *x: jnp.concatenate(x), *parts)
    return jax.tree.map(lambda x: x[order], allsc)


def make_collector(cfg: ImitationConfig, net, env_cfg: Config, chunk: int = 25):
    """``collect(params, scenes, fields, beta, key) -> dict of numpy (T, E, A, ...)``: one mixed
    expert / policy rollout of every scene (evaluation mode). Per step: the observation (``scans``,
    ``state`` = [goal distance, heading, v, w]), the pose (``pos``, ``yaw``), the expert's command
    ``cmd_expert`` and its ``label``, the command applied (``cmd``), whether the expert drove
    (``expert``), ``active`` (before the step), the step's ``reward``, ``arrived`` and ``collided``."""
    from .env import NavEnv
    ecfg = env_cfg.eval_mode().override(episode={"max_steps": cfg.rollout_steps})
    env = NavEnv(ecfg)
    expert = make_expert(ecfg, cfg.expert)
    rb = ecfg.robot

    reset = jax.jit(jax.vmap(env.reset_to))
    stall = state_dim(net) == 5

    @jax.jit
    def run_chunk(params, state, obs, fields, beta, key):
        def body(carry, k):
            state, obs = carry
            k_mix, k_step = jax.random.split(k)
            cmd_exp = expert(fields, state)  # (E, A, 2)
            scans, st = flat_inputs(obs, stall)
            mean, _, _ = net.apply(params, scans, st)
            cmd_pol = command_from_action(mean.reshape(cmd_exp.shape), rb.v_max, rb.w_max)
            use = jax.random.uniform(k_mix, cmd_exp.shape[:1]) < beta
            cmd = jnp.where(use[:, None, None], cmd_exp, cmd_pol)
            label = action_from_command(cmd_exp, rb.v_max, rb.w_max, eps=cfg.label_eps)
            state2, obs2, rew, _, info = env.batch_step_command(k_step, state, cmd)
            rec = {"scans": obs.scans, "state": st.reshape(obs.goal.shape[:-1] + st.shape[-1:]), "label": label,
                   "active": state.active, "expert": jnp.broadcast_to(use[:, None], state.active.shape),
                   "reward": rew, "arrived": info["arrived"], "collided": info["collided"],
                   "pos": state.pos, "yaw": state.yaw, "cmd_expert": cmd_exp, "cmd": info["cmd"]}
            return (state2, obs2), rec

        (state, obs), rec = jax.lax.scan(body, (state, obs), jax.random.split(key, chunk))
        return state, obs, rec

    def collect(params, scenes: Scene, fields: ExpertField, beta: float, key: jax.Array) -> dict:
        e = int(scenes.goal.shape[0])
        k_reset, k_run = jax.random.split(key)
        state, obs = reset(jax.random.split(k_reset, e), scenes)
        recs = []
        for i in range(math.ceil(cfg.rollout_steps / chunk)):
            state, obs, rec = run_chunk(params, state, obs, fields, jnp.float32(beta), jax.random.fold_in(k_run, i))
            recs.append(jax.device_get(rec))
            if not bool(jnp.any(state.active)):
                break
        out = {k: np.concatenate([r[k] for r in recs])[: cfg.rollout_steps] for k in recs[0]}
        return out

    return collect


def mc_returns(reward: np.ndarray, gamma: float) -> np.ndarray:
    """Discounted returns over the time axis 0 (rewards after a trial's end are 0)."""
    g = np.zeros_like(reward[0], dtype=np.float64)
    out = np.zeros(reward.shape, np.float32)
    for t in range(len(reward) - 1, -1, -1):
        g = reward[t] + gamma * g
        out[t] = g
    return out


def to_samples(rec: dict, gamma: float) -> dict:
    """The active steps of a rollout as flat samples: scans (N, F, B), state (N, 4), label (N, 2),
    ret (N,), expert (N,) bool."""
    ret = mc_returns(rec["reward"], gamma)
    m = rec["active"]
    return {"scans": rec["scans"][m].astype(np.float32), "state": rec["state"][m].astype(np.float32),
            "label": rec["label"][m].astype(np.float32), "ret": ret[m], "expert": rec["expert"][m]}


# -- fitting ---------------------------------------------------------------------------------

def make_fitter(cfg: ImitationConfig, net):
    import optax
    tx = optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(cfg.lr))

    def losses(params, batch):
        mean, _, value = net.apply(params, batch["scans"], batch["state"])
        la = jnp.mean(jnp.sum((mean - batch["label"]) ** 2, -1))
        lv = jnp.mean((value - batch["ret"]) ** 2)
        return la + cfg.value_coef * lv, (la, lv)

    @jax.jit
    def step(params, opt_state, batch):
        (loss, (la, lv)), g = jax.value_and_grad(losses, has_aux=True)(params, batch)
        upd, opt_state = tx.update(g, opt_state, params)
        return optax.apply_updates(params, upd), opt_state, loss, la, lv

    eval_loss = jax.jit(losses)
    return tx, step, eval_loss


def _batches(key: jax.Array, n: int, batch: int, count: int) -> np.ndarray:
    """``count`` index batches (count, batch) from successive permutations of range(n) (with
    replacement only across permutations)."""
    per = max(1, n // batch)
    perms = [np.asarray(jax.random.permutation(jax.random.fold_in(key, i), n)) for i in range(math.ceil(count / per))]
    idx = np.concatenate([p[: per * batch] if n >= batch else np.resize(p, batch) for p in perms])
    return idx[: count * batch].reshape(count, batch)


# -- the run ---------------------------------------------------------------------------------

def run_files(out: Path) -> list[str]:
    return [n for n in RUN_FILES if (out / n).exists()]


def imitate(cfg: ImitationConfig, command: str | None = None, progress_fn=None) -> Path:
    """Behaviour cloning + DAgger; returns the run folder (its newest checkpoint is the policy)."""
    cfg = cfg.validate()
    out = Path(cfg.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: is a file, not a folder")
    found = run_files(out)
    if found and not cfg.overwrite:
        raise FileExistsError(f"--out {out}: already holds a run ({', '.join(found)}); start it over with --overwrite "
                              f"(deletes those files) or choose another --out")
    for name in found:
        shutil.rmtree(out / name) if (out / name).is_dir() else (out / name).unlink()
    out.mkdir(parents=True, exist_ok=True)
    (out / "imitation.json").write_text(json.dumps(dataclasses.asdict(cfg), indent=2))
    (out / "command.txt").write_text((command or "python -m lstp_jax.imitation") + "\n")
    with open(out / "metrics.csv", "w", newline="") as f:
        csv.DictWriter(f, fieldnames=METRIC_KEYS).writeheader()

    last_cfg = cfg.env_config(cfg.stages[-1])
    net_kwargs = cfg.net_kwargs()
    net = make_network(cfg.policy, **net_kwargs)
    key = jax.random.PRNGKey(cfg.seed)
    k_init, k_loop = jax.random.split(key)
    params = init_params(net, k_init, last_cfg.lidar.frames, last_cfg.lidar.beam_count)
    collect = make_collector(cfg, net, last_cfg)
    multi_cfg = None if cfg.multi_stage is None else cfg.env_config(cfg.multi_stage)
    collect_multi = None if multi_cfg is None else make_collector(cfg, net, multi_cfg)
    tx, fit_step, eval_loss = make_fitter(cfg, net)
    opt_state = tx.init(params)
    data: dict | None = None
    history, env_steps, t0 = [], 0, time.time()
    bar = None
    if not cfg.no_progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=cfg.iterations * cfg.updates, unit="upd", dynamic_ncols=True, desc="imitation")
    try:
        for it in range(cfg.iterations):
            k_it = jax.random.fold_in(k_loop, it)
            k_scene, k_roll, k_fit = jax.random.split(k_it, 3)
            beta = cfg.beta(it)
            if bar is not None:
                bar.set_description(f"iter {it}: planning")
            scenes = draw_scenes(cfg, k_scene, cfg.episodes)
            fields = plan_fields(scenes, last_cfg, cfg.expert)
            if bar is not None:
                bar.set_description(f"iter {it}: rollout (beta {beta:.2f})")
            rec = collect(params, scenes, fields, beta, k_roll)
            new = to_samples(rec, cfg.gamma)
            env_steps += int(rec["active"].sum())
            arrived = rec["arrived"].any(0).reshape(-1)  # per agent-trial
            collided = rec["collided"].any(0).reshape(-1)
            if collect_multi is not None:
                k_ms, k_mr = jax.random.split(jax.random.fold_in(k_it, 7))
                if bar is not None:
                    bar.set_description(f"iter {it}: planning {cfg.multi_stage}")
                m_scenes = sample_scenes(multi_cfg, k_ms, cfg.multi_episodes)
                m_fields = plan_fields(m_scenes, multi_cfg, cfg.expert)
                m_rec = collect_multi(params, m_scenes, m_fields, beta, k_mr)
                m_new = to_samples(m_rec, cfg.gamma)
                new = {k: np.concatenate([new[k], m_new[k]]) for k in new}
                env_steps += int(m_rec["active"].sum())
                arrived = np.concatenate([arrived, m_rec["arrived"].any(0).reshape(-1)])
                collided = np.concatenate([collided, m_rec["collided"].any(0).reshape(-1)])
            data = new if data is None else {k: np.concatenate([data[k], new[k]])[-cfg.max_samples:] for k in new}
            n = len(data["label"])
            if bar is not None:
                bar.set_description(f"iter {it}: fitting ({n} samples)")
            idx = _batches(k_fit, n, cfg.batch_size, cfg.updates)
            probe = {k: jnp.asarray(v[idx[0]]) for k, v in data.items() if k != "expert"}
            loss0 = float(eval_loss(params, probe)[0])
            la_s = lv_s = loss_s = 0.0
            tail = max(1, cfg.updates // 10)
            for u in range(cfg.updates):
                batch = {k: jnp.asarray(v[idx[u]]) for k, v in data.items() if k != "expert"}
                params, opt_state, loss, la, lv = fit_step(params, opt_state, batch)
                if u >= cfg.updates - tail:
                    loss_s, la_s, lv_s = loss_s + float(loss), la_s + float(la), lv_s + float(lv)
                if bar is not None:
                    bar.update(1)
                    if u % 20 == 0:
                        bar.set_postfix(loss=f"{float(loss):.3f}", refresh=False)
            row = {"update": it + 1, "beta": beta,
                   "episodes": cfg.episodes + (cfg.multi_episodes if cfg.multi_stage else 0), "samples": len(new["label"]),
                   "dataset": n, "expert_frac": float(new["expert"].mean()) if len(new["expert"]) else 0.0,
                   "SR": float(arrived.mean()), "CR": float(collided.mean()),
                   "TR": float(1.0 - arrived.mean() - collided.mean()), "loss_start": loss0,
                   "loss": loss_s / tail, "loss_actor": la_s / tail, "loss_value": lv_s / tail,
                   "wall_s": time.time() - t0}
            history.append(row)
            with open(out / "metrics.csv", "a", newline="") as f:
                csv.DictWriter(f, fieldnames=METRIC_KEYS).writerow(row)
            msg = (f"iter {it}: beta {beta:.2f}, rollout SR {row['SR']:.2f} CR {row['CR']:.2f} "
                   f"({row['samples']} samples, {100 * row['expert_frac']:.0f} % expert steps), data {n}, "
                   f"loss {loss0:.3f} -> {row['loss']:.3f} (actor {row['loss_actor']:.3f}, value {row['loss_value']:.3f})")
            (bar.write if bar is not None else print)(msg)
            if progress_fn is not None:
                progress_fn(row)
            env_d = last_cfg.to_dict()
            meta = {"policy": cfg.policy, "net_kwargs": net_kwargs, "env_config": env_d,
                    "config_hash": ckpt_mod.config_hash(env_d), "update": it + 1, "agent_steps": env_steps,
                    "step": env_steps, "stage": cfg.stages[-1], "stage_index": len(cfg.stages) - 1,
                    "source": "lstp_jax.imitation", "imitation_config": dataclasses.asdict(cfg), "history": history,
                    "wall_s": time.time() - t0,
                    "machine": f"{platform.node()} {platform.machine()} {os.cpu_count()} cpu, jax {jax.__version__} "
                               f"{jax.default_backend()}"}
            saved = ckpt_mod.save(out, it + 1, params, None, meta, keep=cfg.keep_checkpoints)
    finally:
        if bar is not None:
            bar.close()
    print(f"saved {saved}", flush=True)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    a = parse_valid(ImitationConfig, argv, prog="python -m lstp_jax.imitation", description=__doc__.split("\n\n")[0])
    if a is None:
        return 2
    try:
        imitate(a, command=" ".join(shlex.quote(x) for x in ["python", "-m", "lstp_jax.imitation"] + argv))
    except (ValueError, FileExistsError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
