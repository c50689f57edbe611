"""``python -m lstp_jax.train``: PPO training with the curriculum, checkpoints and resume.

Flags start from a named recipe (``RECIPES``, ``--recipe NAME``; flags given override it):

* ``demo`` (used when ``--recipe`` is not given): a short CPU training of LSTP-Net on
  ``single-5`` at a 15 Hz control rate that visibly learns, into ``runs/default``;
* ``lstp-nav``: LSTP-Net through the curriculum after a warm start that clones the planner
  expert with behaviour cloning + DAgger (``--warm-start dagger``, ``lstp_jax.imitation``) into
  OUT/imitation (docs/training-log.md, attempt 18);
* ``lstp-nav-ppo``: the same curriculum with pure PPO from a random network, as the paper trains;
* ``spec``: every field at its ``TrainConfig`` default, the spec's (60 Hz, 2500-step episodes).

So ``python -m lstp_jax.train --seed 1`` is the demo with another seed, not a silent switch to
the spec's settings. ``--help`` lists every field with its ``TrainConfig`` default.

A run folder holds one run. A fresh start (no ``--resume``) into a folder that already holds run
files (``config.json``, ``metrics.csv``, ``checkpoints/``, ...) is refused with a one-line error
naming ``--resume`` and ``--overwrite``; ``--overwrite`` deletes those run files first (other files
in the folder are left alone). So running the no-argument default twice refuses the second time;
``python -m lstp_jax.train --overwrite`` (no other flag) runs the embedded default again over
``runs/default``. ``--resume`` of a run that already reached ``--total-steps`` says so and saves
nothing; a partial checkpoint left by a kill during a save (orbax's
``checkpoints/step_*.orbax-checkpoint-tmp*``, or ``checkpoints/.tmp-*`` of older runs) is removed
when the run is resumed.

Brax-style functional core: ``train(config, progress_fn=None) -> run folder``; the command
is a thin wrapper that parses a ``TrainConfig`` with tyro.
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
from typing import Callable, Literal, Optional

import jax
import jax.numpy as jnp

from . import checkpoint as ckpt_mod
from .cli import use_compilation_cache
from .config import PRESETS, PROGRESS_MEASURES, REWARD_CALIBRATIONS, SINGLE_ROBOT_STAGES, Config, preset
from .env import NavEnv
from .networks import POLICIES, RANGE_ENCODINGS, make_network, network_kwargs, resolve_compute_dtype
from .ppo import PPOConfig, make_train, shard_runner


REWARD_OVERRIDES = {"pass_coef": "passing norm", "proximity_coef": "proximity term",
                    "corridor_coef": "swept-corridor price", "r_collision": "collision price",
                    "time_coef": "time price", "r_arrival": "arrival reward",
                    "collision_distance": "collision margin in training",
                    "ttc_coef": "robot time-to-collision price"}
"""``TrainConfig`` fields that, when set, override the same ``RewardConfig`` field of the calibration
(with the words ``scripts/ship_checkpoint.py`` writes for each beside a shipped checkpoint)."""


@dataclass(frozen=True)
class TrainConfig:
    """Training command configuration (every field is a command-line flag)."""

    policy: Literal["lstp", "gru", "linear", "cnn"] = "lstp"
    """network: LSTP-Net, GRU, Linear or CNN policy (SPEC §7)"""
    preset: str = "single-5"
    """curriculum stage to start at (single-5, single-30, multi-10)"""
    curriculum: bool = True
    """advance single-5 -> single-30 -> multi-10 on the rolling success rate"""
    stages: tuple[str, ...] = ("single-5", "single-30", "multi-10")
    advance_sr: float = 0.9
    """rolling training success rate that advances the curriculum"""
    advance_window: int = 20
    """updates in the rolling success-rate window"""
    min_stage_updates: int = 20
    """updates a stage runs at least before it may advance"""
    max_stage_updates: int = 0
    """advance after this many updates in a stage even below --advance-sr (0: never force)"""
    total_steps: int = 245_760
    """agent-steps to train for (the default is a few minutes on a 2-core CPU)"""
    num_envs: int = 16
    """parallel environments in single-agent stages"""
    num_envs_multi: int = 4
    """parallel environments in multi-agent stages (x agents each)"""
    reward: Literal["hs", "conventional"] = "hs"
    """obstacle reward: heading-stability (HS) or conventional (proximity only)"""
    reward_calibration: Literal["paper", "calibrated", "calibrated-rh", "calibrated-rh-wide"] = "paper"
    """paper: the reward constants of SPEC §5; calibrated: ``config.REWARD_CALIBRATIONS["calibrated"]``
    on top of them (a collision priced at -10 instead of -2); calibrated-rh: the same plus the
    right-hand passing norm (``RewardConfig.pass_coef`` 0.05); calibrated-rh-wide: a wide pass asked
    for (0.1 per robot within 3 m that would pass less than 1 m to the left)"""
    pass_coef: Optional[float] = None
    """the right-hand passing norm's weight per step (``RewardConfig.pass_coef``); None: the reward
    calibration's (0 except ``calibrated-rh`` and ``calibrated-rh-wide``)"""
    proximity_coef: Optional[float] = None
    """the proximity term's weight per step (``RewardConfig.proximity_coef``, SPEC §5: 0.03): the price
    of driving within ``proximity_distance`` of an obstacle or robot; None: the reward calibration's
    (the spec's 0.03 in every calibration). Scaled by --step-reward-hz like the spec's value"""
    corridor_coef: Optional[float] = None
    """the swept-corridor price's weight per step (``RewardConfig.corridor_coef``, not in the paper):
    up to this much when the robot, at its speed, would come within 0.1 m of a scanned point within
    1 s; None: the reward calibration's (0, off, in every calibration)"""
    ttc_coef: Optional[float] = None
    """the robot time-to-collision price's weight per step (``RewardConfig.ttc_coef``, not in the
    paper): up to this much when another robot, both driving on at their current velocities, would
    come within 0.1 m of this one within 1 s; None: the reward calibration's (0, off, in every
    calibration)"""
    static_robots: float = 0.0
    """share of the robots of each multi-robot training scene that stand still for the whole scene
    (``EpisodeConfig.static_fraction``, not in the paper; probe 45): static disks like the evaluation's
    robots that arrived or collided (SPEC §6), which training otherwise never shows; their samples
    are left out of the PPO loss. 0: off"""
    time_coef: Optional[float] = None
    """the time price per step (``RewardConfig.time_coef``, not in the paper): paid on every step that
    is not an arrival or a collision; None: the reward calibration's (0, off, in every calibration).
    Scaled by --step-reward-hz like the spec's per-step terms"""
    r_collision: Optional[float] = None
    """the price of a collision (``RewardConfig.r_collision``, SPEC §5: -2); None: the reward
    calibration's (-10 in every calibration but ``paper``). Not scaled by --step-reward-hz: it is paid
    once per collision"""
    r_arrival: Optional[float] = None
    """the arrival reward (``RewardConfig.r_arrival``, SPEC §5: 2); None: the reward calibration's (2
    in every calibration). Not scaled by --step-reward-hz: it is paid once per arrival"""
    goal_progress: Optional[Literal["distance_angle", "distance", "geodesic"]] = None
    """what the goal term measures progress on (``RewardConfig.progress``): distance_angle, the norm of
    [goal distance, goal angle] (SPEC §5, the original code: turning towards the goal pays, turning
    away costs), distance alone (not in the paper: turning in place is free), or geodesic (not in
    the paper: the norm of [the shortest collision-free way to the goal, the angle to the direction
    it leaves the robot], from a distance field over the static obstacles, ``lstp_jax.geodesic``:
    a detour no longer costs); None: the calibration's (distance_angle in every calibration)"""
    collision_distance: Optional[float] = None
    """m, the clearance below which training counts a collision (``RewardConfig.collision_distance``,
    SPEC §5: 0.01); None: the calibration's (0.01 in every calibration). A larger value is a margin
    that training prices like contact; evaluation always uses its protocol's criterion
    (``protocols.eval_config``), so the tables measure contact"""
    curriculum_signal: Literal["episodes", "trials"] = "episodes"
    """what the rolling success rate counts. episodes: arrivals / (arrivals + collisions), each
    local-replay restore counted as a failure; trials: whole agent-trials, a clean arrival (no
    collision since the fresh start) over all trials ended by an arrival or a re-spawn"""
    stagger_resets: bool = False
    """start each environment's episode clock at a random step, so scene re-draws are spread over
    the updates instead of restarting every environment on the same step"""
    control_hz: float = 60.0
    """control rate of the simulator during training (SPEC default 60 Hz)"""
    max_steps: int = 2500
    """episode limit T_max (steps) before the scene is re-drawn"""
    noise: bool = True
    """sensor and slip noise on"""
    step_reward_hz: float = 0.0
    """control rate the per-step obstacle terms (HS c_hs and the proximity coefficient, SPEC §5) are
    calibrated for: at another --control-hz they are multiplied by step_reward_hz / control_hz, so
    their weight per second of driving stays what it is at that rate (60: the spec's calibration;
    0: use the per-step values as they are, whatever the control rate)"""
    replay_len: int = 300
    """local-replay buffer N in steps (SPEC: 300 = 5 s at 60 Hz; 75 keeps those 5 s at 15 Hz)"""
    frame_stride: int = 1
    """control steps between the 5 stacked LiDAR frames (``LidarConfig.frame_stride``; SPEC and the
    paper: 1, consecutive scans, 0.27 s of history at 15 Hz; 5 spreads the stack over 1.33 s at 15 Hz,
    a departure from the paper). The checkpoint's config carries it to evaluation, PyBullet and export"""
    range_encoding: str = "linear"
    """how the network reads its scan ranges (``networks.encode_ranges``): ``linear``, d / max_range
    (SPEC §7, the paper); ``log``, a log scale from the body's edge, ~6x the resolution of the last
    centimetres of clearance (a departure from the paper, attempt 32). Carried by the checkpoint's
    network kwargs to evaluation, PyBullet and export"""
    stall_input: bool = False
    """give the network a fifth state input: the seconds since its goal distance last fell 0.1 m
    (``lidar.stall_progress``) below its best, restarted at every restore, re-spawn and new goal
    (``Observation.stall``, / 10 s clipped to 1; not in the paper). A reactive policy that stops in
    front of an obstacle sees the same scan every step; this input changes while it stays there.
    Carried by the checkpoint's network kwargs to evaluation"""
    num_obstacles: int = -1
    """override the preset's obstacle count (-1: the preset's)"""
    seed: int = 0
    out: str = "runs/default"
    """run folder (config, metrics.csv, tb/, checkpoints/)"""
    recipe: Optional[str] = None
    """the named recipe the other flags start from (``RECIPES``: demo, spec, lstp-nav,
    lstp-nav-ppo; the command line uses demo when it is not given)"""
    resume: Optional[str] = None
    """continue the run in this folder after a stop (same steps, optimiser, stage and RNG)"""
    overwrite: bool = False
    """start afresh in an --out folder that already holds a run: delete its run files first
    (config.json, metrics.csv, command.txt, curriculum.log, checkpoints/, tb/, imitation/, average/)"""
    chunk_updates: int = 1
    """PPO updates per compiled chunk (the Python loop logs between chunks)"""
    checkpoint_every: int = 10
    """updates between checkpoints (and always at the end)"""
    keep_checkpoints: int = 3
    """checkpoints kept in the run folder, the newest (0 keeps every one)"""
    average_last: int = 0
    """with K >= 1, the run's end also writes the uniform weight average of its last K checkpoints
    (``checkpoint.average``; updates --checkpoint-every apart) as OUT/average, a checkpoint that
    ``lstp_jax.evaluate OUT/average`` loads (fewer if the run has fewer); 0: none"""
    final_kl_anneal: float = 0.0
    """fraction of --total-steps at the end of the run over which the KL target of PPO's adaptive step
    size (--ppo.target-kl) falls linearly to --final-kl-scale times its value, so that the last
    updates move the policy less and the final checkpoint is the policy the run converged to (not in
    the paper; 0: off, the spec's constant target). The step size still stops at --ppo.lr-min"""
    final_kl_scale: float = 0.1
    """the KL target's factor at the end of the run under --final-kl-anneal"""
    net_hidden: int = 256
    """hidden size of the encoder (SPEC: 256)"""
    compute_dtype: Literal["auto", "float32", "bfloat16"] = "auto"
    """dtype of the network's matmuls during training: bfloat16 multiplies with float32
    accumulation (parameters, optimiser and everything else stay float32; ~1.2-2x faster on CPUs
    with AMX / AVX512-BF16, slower where it is emulated); float32 is the exact path; auto picks
    bfloat16 on a GPU or a CPU with native bfloat16 matmuls, else float32
    (``networks.resolve_compute_dtype``). Evaluation and export always run float32."""
    init_log_std: float = 0.0
    """initial value of the policy's learned log-std, both action dims (SPEC: 0)"""
    init_params: Optional[str] = None
    """warm start: begin from the policy parameters of this checkpoint (run folder or checkpoint
    folder; same --policy and network size), with a fresh optimiser (then --init-log-std, if not 0,
    is applied on top)"""
    warm_start: Literal["none", "dagger"] = "none"
    """``dagger``: before PPO, clone the planner expert into OUT/imitation with behaviour cloning +
    DAgger (``lstp_jax.imitation`` on the single-robot stages of --stages, at this run's policy,
    network size, control rate and seed) and start PPO from it as --init-params would (recipe
    ``lstp-nav``, docs/training-log.md attempt 18); ``none``: PPO from the random
    initialisation (SPEC) or from --init-params"""
    dagger_iterations: int = 4
    """DAgger iterations of the ``dagger`` warm start (``lstp_jax.imitation --iterations``)"""
    dagger_episodes: int = 96
    """scenes per DAgger iteration (``lstp_jax.imitation --episodes``)"""
    dagger_updates: int = 400
    """Adam steps per DAgger iteration (``lstp_jax.imitation --updates``)"""
    dagger_multi_episodes: int = 0
    """scenes per DAgger iteration of the last multi-robot stage of --stages as well, every robot
    labelled by the expert that avoids the others (``lstp_jax.imitation --multi-stage`` with
    ``--expert.robots orca``: NH-ORCA on the planner's carrot, passing on the right); 0: off"""
    teacher_coef: float = 0.0
    """the planner expert as a teacher through PPO (not in the paper): the weight of a behaviour-cloning
    term (squared error of the policy mean to the expert's label, ``ppo.teacher_loss``) added to every
    PPO minibatch's loss, on DAgger data: every --teacher-every updates the current policy drives
    --teacher-episodes fresh scenes of --teacher-stage (deterministic, evaluation mode) and the planner
    expert (``lstp_jax.expert``) labels every state it visits; the newest --teacher-samples samples are
    kept. In every stage, the multi-robot ones included (the single-robot skill is taught throughout).
    0: off, PPO alone (the paper)"""
    teacher_every: int = 10
    """updates between two teacher collections (the first before update 1, and after a --resume)"""
    teacher_episodes: int = 32
    """scenes the current policy drives per teacher collection"""
    teacher_samples: int = 50_000
    """teacher samples kept (the newest)"""
    teacher_batch: int = 256
    """teacher samples per PPO minibatch"""
    teacher_channels: Literal["both", "speed", "turn"] = "both"
    """the action channels the teacher's term weighs: both (v and w), speed (v alone: the expert's
    slowing near obstacles) or turn (w alone)"""
    teacher_stage: str = "single-30"
    """the single-robot world the teacher's scenes are drawn from"""
    ppo: PPOConfig = field(default_factory=lambda: PPOConfig(rollout_len=64))
    """PPO settings (SPEC §8 defaults except a shorter rollout for the embedded default)"""
    devices: int = 0
    """shard the environment batch over this many devices (0 = all visible)"""
    progress: bool = True
    """show a progress bar"""
    tensorboard: bool = True

    def validate(self) -> "TrainConfig":
        def need(ok, name, v, allowed):
            if not ok:
                raise ValueError(f"--{name.replace('_', '-')} = {v!r} is invalid; allowed: {allowed}")
        need(self.policy in POLICIES, "policy", self.policy, ", ".join(POLICIES))
        need(self.preset in PRESETS, "preset", self.preset, ", ".join(PRESETS))
        for s in self.stages:
            need(s in PRESETS, "stages", s, ", ".join(PRESETS))
        need(self.preset in self.stages, "preset", self.preset, f"one of --stages {self.stages}")
        need(0 < self.advance_sr <= 1, "advance_sr", self.advance_sr, "(0, 1]")
        need(self.advance_window >= 1, "advance_window", self.advance_window, ">= 1")
        need(self.total_steps >= 1, "total_steps", self.total_steps, ">= 1")
        need(self.num_envs >= 1, "num_envs", self.num_envs, ">= 1")
        need(self.num_envs_multi >= 1, "num_envs_multi", self.num_envs_multi, ">= 1")
        need(math.isfinite(self.static_robots) and 0 <= self.static_robots < 1, "static_robots",
             self.static_robots, "a number in [0, 1)")
        need(math.isfinite(self.control_hz) and self.control_hz > 0, "control_hz", self.control_hz, "> 0 Hz")
        need(math.isfinite(self.step_reward_hz) and self.step_reward_hz >= 0, "step_reward_hz",
             self.step_reward_hz, "0 (off) or a rate > 0 Hz")
        need(self.max_steps >= 1, "max_steps", self.max_steps, ">= 1")
        need(isinstance(self.frame_stride, int) and self.frame_stride >= 1, "frame_stride", self.frame_stride,
             "an integer >= 1 (1: consecutive scans, the spec)")
        need(self.range_encoding in RANGE_ENCODINGS, "range_encoding", self.range_encoding,
             ", ".join(RANGE_ENCODINGS))
        need(self.chunk_updates >= 1, "chunk_updates", self.chunk_updates, ">= 1")
        need(self.checkpoint_every >= 1, "checkpoint_every", self.checkpoint_every, ">= 1")
        need(self.keep_checkpoints >= 0, "keep_checkpoints", self.keep_checkpoints, ">= 0")
        need(self.average_last >= 0, "average_last", self.average_last, ">= 0 (0: no average)")
        need(isinstance(self.final_kl_anneal, (int, float)) and 0 <= self.final_kl_anneal <= 1, "final_kl_anneal",
             self.final_kl_anneal, "a fraction in [0, 1] (0: off)")
        need(isinstance(self.final_kl_scale, (int, float)) and 0 < self.final_kl_scale <= 1, "final_kl_scale",
             self.final_kl_scale, "a factor in (0, 1]")
        need(self.final_kl_anneal == 0 or self.ppo.kl_adaptive_lr, "final_kl_anneal", self.final_kl_anneal,
             "0 while --ppo.no-kl-adaptive-lr (the anneal lowers the adaptive rule's KL target)")
        need(self.average_last == 0 or self.keep_checkpoints == 0 or self.keep_checkpoints >= self.average_last,
             "keep_checkpoints", self.keep_checkpoints, f"0 (all) or >= --average-last ({self.average_last}), "
             f"so that the checkpoints to average are kept")
        need(self.net_hidden >= 4 and self.net_hidden % 4 == 0, "net_hidden", self.net_hidden,
             "a multiple of 4 (attention heads) >= 4")
        need(math.isfinite(self.init_log_std) and -5.0 <= self.init_log_std <= 2.0, "init_log_std",
             self.init_log_std, "[-5, 2]")
        need(self.devices >= 0, "devices", self.devices, ">= 0")
        need(self.pass_coef is None or (isinstance(self.pass_coef, (int, float)) and self.pass_coef >= 0),
             "pass_coef", self.pass_coef, "None or >= 0")
        finite = lambda v, ok: v is None or (isinstance(v, (int, float)) and math.isfinite(v) and ok(v))  # noqa: E731
        for name in ("proximity_coef", "corridor_coef", "ttc_coef", "time_coef", "r_arrival"):
            need(finite(getattr(self, name), lambda v: v >= 0), name, getattr(self, name), "None or a finite number >= 0")
        need(finite(self.collision_distance, lambda v: 0 < v < 1), "collision_distance", self.collision_distance,
             "None or a finite number of metres in (0, 1)")
        need(finite(self.r_collision, lambda v: v <= 0),
             "r_collision", self.r_collision, "None or a finite number <= 0")
        need(self.goal_progress is None or self.goal_progress in PROGRESS_MEASURES, "goal_progress",
             self.goal_progress, "None, " + ", ".join(PROGRESS_MEASURES))
        need(self.reward_calibration in REWARD_CALIBRATIONS, "reward_calibration", self.reward_calibration,
             ", ".join(REWARD_CALIBRATIONS))
        need(finite(self.teacher_coef, lambda v: v >= 0) and self.teacher_coef is not None, "teacher_coef",
             self.teacher_coef, "a finite number >= 0 (0: off)")
        for name in ("teacher_every", "teacher_episodes", "teacher_batch"):
            need(isinstance(getattr(self, name), int) and getattr(self, name) >= 1, name, getattr(self, name),
                 "an integer >= 1")
        need(isinstance(self.teacher_samples, int) and self.teacher_samples >= self.teacher_batch, "teacher_samples",
             self.teacher_samples, f"an integer >= --teacher-batch ({self.teacher_batch})")
        need(self.teacher_channels in TEACHER_CHANNELS, "teacher_channels", self.teacher_channels,
             ", ".join(TEACHER_CHANNELS))
        need(self.teacher_stage in SINGLE_ROBOT_STAGES, "teacher_stage", self.teacher_stage,
             ", ".join(SINGLE_ROBOT_STAGES) + " (the planner expert ignores other robots)")
        need(self.warm_start in ("none", "dagger"), "warm_start", self.warm_start, "none, dagger")
        if self.warm_start == "dagger":
            need(not self.init_params, "init_params", self.init_params,
                 "none with --warm-start dagger (the warm start is the cloned policy)")
            need(bool(self.dagger_stages()), "stages", self.stages,
                 "at least one single-robot random-world stage for --warm-start dagger")
            for name in ("dagger_iterations", "dagger_episodes", "dagger_updates"):
                need(getattr(self, name) >= 1, name, getattr(self, name), ">= 1")
            need(self.dagger_multi_episodes >= 0, "dagger_multi_episodes", self.dagger_multi_episodes, ">= 0")
            need(self.dagger_multi_episodes == 0 or self.dagger_multi_stage() is not None, "dagger_multi_episodes",
                 self.dagger_multi_episodes, "0 when --stages has no multi-robot stage")
        self.ppo.validate()
        return self

    def dagger_stages(self) -> tuple[str, ...]:
        """The stages the ``dagger`` warm start draws its scenes from: the single-robot random worlds."""
        return tuple(s for s in self.stages if s in SINGLE_ROBOT_STAGES)

    def dagger_multi_stage(self) -> Optional[str]:
        """The multi-robot stage of the ``dagger`` warm start's ``--dagger-multi-episodes``: the last
        stage of --stages with several robots (None if there is none)."""
        multi = [s for s in self.stages if PRESETS[s].world.num_agents > 1]
        return multi[-1] if multi else None

    def imitation_config(self, out: str | Path):
        """The ``lstp_jax.imitation`` config of the ``dagger`` warm start, into ``out``."""
        from .expert import ExpertConfig
        from .imitation import ImitationConfig
        multi = dict(multi_stage=self.dagger_multi_stage(), multi_episodes=self.dagger_multi_episodes,
                     expert=ExpertConfig(robots="orca")) if self.dagger_multi_episodes else {}
        return ImitationConfig(out=str(out), policy=self.policy, net_hidden=self.net_hidden, **multi,
                               stages=self.dagger_stages(), iterations=self.dagger_iterations,
                               episodes=max(self.dagger_episodes, len(self.dagger_stages())),
                               updates=self.dagger_updates, control_hz=self.control_hz,
                               max_steps=self.max_steps, rollout_steps=min(400, self.max_steps), seed=self.seed,
                               frame_stride=self.frame_stride, range_encoding=self.range_encoding,
                               stall_input=self.stall_input,
                               overwrite=True, no_progress=not self.progress)

    def env_config(self, stage: str) -> Config:
        """The environment config of one curriculum stage with this run's overrides."""
        world = {} if self.num_obstacles < 0 else {"num_obstacles": self.num_obstacles}
        base = preset(stage)
        reward = {"obstacle_reward": self.reward, **REWARD_CALIBRATIONS[self.reward_calibration]}
        reward.update({k: getattr(self, k) for k in REWARD_OVERRIDES if getattr(self, k) is not None})
        if self.goal_progress is not None:
            reward["progress"] = self.goal_progress
        if self.step_reward_hz > 0:
            k = self.step_reward_hz / self.control_hz
            prox = reward.get("proximity_coef", base.reward.proximity_coef)
            reward.update(hs_coef=base.reward.hs_coef * k, proximity_coef=prox * k,
                          time_coef=reward.get("time_coef", base.reward.time_coef) * k)
        c = base.override(reward=reward,
                                   robot={"dt": 1.0 / self.control_hz},
                                   episode={"max_steps": self.max_steps, "static_fraction":
                                            self.static_robots if base.world.num_agents > 1 else 0.0},
                                   world=world,
                                   replay={"buffer_len": self.replay_len},
                                   lidar={"frame_stride": self.frame_stride})
        return c if self.noise else c.without_noise()

    def envs_for(self, stage: str) -> int:
        return self.num_envs if preset(stage).world.num_agents == 1 else self.num_envs_multi

    def net_kwargs(self, stage: str) -> dict:
        kw = network_kwargs(self.env_config(stage), self.range_encoding, self.stall_input)
        if self.policy != "cnn":
            kw["hidden"] = self.net_hidden
        return kw

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @staticmethod
    def from_dict(d: dict) -> "TrainConfig":
        d = dict(d)
        d["ppo"] = PPOConfig(**d.get("ppo", {}))
        d["stages"] = tuple(d.get("stages", TrainConfig.stages))
        names = {f.name for f in dataclasses.fields(TrainConfig)}
        bad = set(d) - names
        if bad:
            raise ValueError(f"unknown training config field(s): {sorted(bad)}")
        return TrainConfig(**d)


RESUME_MAY_CHANGE = frozenset({
    "total_steps", "curriculum", "advance_sr", "advance_window", "min_stage_updates", "max_stage_updates",
    "out", "resume", "overwrite", "recipe", "init_params", "chunk_updates", "checkpoint_every", "keep_checkpoints",
    "average_last", "progress", "tensorboard", "devices", "compute_dtype", "curriculum_signal",
    "final_kl_anneal", "final_kl_scale"})
"""The schedule fields a ``--resume`` may change; any other field that differs from the run's is refused."""

TEACHER_CHANNELS = {"both": (1.0, 1.0), "speed": (1.0, 0.0), "turn": (0.0, 1.0)}
"""``--teacher-channels``: the weights of the (v, w) channels in ``ppo.teacher_loss``."""

METRIC_KEYS = ("update", "agent_steps", "stage", "SR", "CR", "TR", "episodes", "return", "reward_per_step",
               "arrival_steps", "rolling_SR", "trial_SR", "loss", "loss/policy", "loss/value", "entropy", "approx_kl",
               "clip_frac", "explained_variance", "grad_norm", "lr", "value_mean", "steps_per_s", "wall_s")
TEACHER_KEYS = ("loss/teacher", "teacher_samples")
"""The columns a run with ``--teacher-coef`` adds to ``METRIC_KEYS`` (absent otherwise, so that every
column of a metrics CSV is a number)."""


def metric_keys(cfg: "TrainConfig") -> tuple[str, ...]:
    """The metrics CSV's columns for a run of ``cfg``."""
    return (METRIC_KEYS + (TEACHER_KEYS if cfg.teacher_coef > 0 else ())
            + (("target_kl",) if cfg.final_kl_anneal > 0 else ()))


def kl_scale_at(cfg: "TrainConfig", agent_steps: int) -> float:
    """The factor on PPO's KL target for the update that starts after ``agent_steps``: 1 until the
    last ``cfg.final_kl_anneal`` of ``cfg.total_steps``, then linear down to ``cfg.final_kl_scale``
    at the budget's end (``--final-kl-anneal``)."""
    if cfg.final_kl_anneal <= 0:
        return 1.0
    start = cfg.total_steps * (1.0 - cfg.final_kl_anneal)
    frac = min(1.0, max(0.0, (agent_steps - start) / (cfg.total_steps * cfg.final_kl_anneal)))
    return 1.0 - (1.0 - cfg.final_kl_scale) * frac


class _Stage:
    """A compiled trainer for one curriculum stage."""

    def __init__(self, cfg: TrainConfig, stage: str):
        self.name = stage
        self.env_config = cfg.env_config(stage)
        self.env = NavEnv(self.env_config)
        self.net_kwargs = cfg.net_kwargs(stage)
        self.compute_dtype = resolve_compute_dtype(cfg.compute_dtype)
        self.net = make_network(cfg.policy, compute_dtype=self.compute_dtype, **self.net_kwargs)
        self.num_envs = cfg.envs_for(stage)
        self.steps_per_update = cfg.ppo.rollout_len * self.num_envs * self.env.num_agents
        ppo = cfg.ppo
        if ppo.anneal_lr:  # the anneal horizon: this run's budget in this stage's updates
            ppo = dataclasses.replace(ppo, total_updates_for_anneal=max(1, math.ceil(
                cfg.total_steps / self.steps_per_update)))
        self.trainer = make_train(self.env, self.net, ppo, self.num_envs, stagger=cfg.stagger_resets,
                                  teacher_coef=cfg.teacher_coef, teacher_batch=cfg.teacher_batch,
                                  teacher_channels=TEACHER_CHANNELS[cfg.teacher_channels])


def _devices(cfg: TrainConfig):
    devs = jax.devices()
    return devs[: cfg.devices] if cfg.devices else devs


def train(cfg: TrainConfig, progress_fn: Callable[[dict], None] | None = None,
          command: str | None = None) -> Path:
    """Train; returns the run folder. ``progress_fn(row)`` is called after every update."""
    if cfg.resume:
        saved = load_saved_config(cfg.resume)
        for f in dataclasses.fields(TrainConfig):
            k = f.name
            if k not in RESUME_MAY_CHANGE and getattr(saved, k) != getattr(cfg, k):
                raise ValueError(f"--resume {cfg.resume}: --{k.replace('_', '-')} = {getattr(cfg, k)!r} differs from "
                                 f"the run's {getattr(saved, k)!r}; only the schedule fields "
                                 f"({', '.join(sorted(RESUME_MAY_CHANGE))}) may change on resume")
    cfg = cfg.validate()
    if cfg.resume and cfg.overwrite:
        raise ValueError(f"--resume {cfg.resume} and --overwrite exclude each other: --resume continues the run, "
                         f"--overwrite deletes it")
    run = Path(cfg.out if not cfg.resume else cfg.resume)
    if run.exists() and not run.is_dir():
        raise ValueError(f"--out {run}: is a file, not a folder; choose another --out")
    found = [] if cfg.resume else run_files(run)
    if found and not cfg.overwrite:
        raise RunExistsError(
            f"--out {run}: already holds a run ({', '.join(found)}); continue it with --resume {run}, "
            f"start it over with --overwrite (deletes those run files), or choose another --out")
    devices = _devices(cfg)
    if cfg.warm_start == "dagger" and not cfg.resume:  # clone the planner expert first (init_params is None)
        _remove_run_files(run, found)  # --overwrite
        found = []
        from .imitation import imitate
        print(f"warm start: behaviour cloning + DAgger of the planner expert into {run / 'imitation'}", flush=True)
        imitate(cfg.imitation_config(run / "imitation"), command=(command or "python -m lstp_jax.train") +
                "  # its --warm-start dagger")

    stage_idx = cfg.stages.index(cfg.preset)
    stage = _Stage(cfg, cfg.stages[stage_idx])
    warm_path = run / "imitation" if cfg.warm_start == "dagger" else cfg.init_params
    warm = None if cfg.resume else _warm_start_policy(cfg, stage, warm_path)  # read before the folder is cleared
    _remove_run_files(run, found)  # --overwrite
    run.mkdir(parents=True, exist_ok=True)
    key = jax.random.PRNGKey(cfg.seed)
    history: list[tuple[float, float]] = []  # (arrived, episodes) per update of the current stage
    update, agent_steps, stage_updates, wall0 = 0, 0, 0, 0.0
    if cfg.resume:
        for tmp in ckpt_mod.clean_partial(run):
            print(f"removed {tmp}: a partial checkpoint left by an interrupted save", flush=True)
        ck = ckpt_mod.latest(run)
        meta = ckpt_mod.read_meta(ck)
        if meta["agent_steps"] >= cfg.total_steps:
            print(f"nothing to do: the run is at {meta['agent_steps']} agent-steps (--total-steps "
                  f"{cfg.total_steps}); raise --total-steps to train on", flush=True)
            return run
        stage_idx = meta["stage_index"]
        stage = _Stage(cfg, cfg.stages[stage_idx])
        target = stage.trainer.init(jax.random.PRNGKey(0))
        runner = ckpt_mod.restore_runner(ck, target)
        update, agent_steps = meta["update"], meta["agent_steps"]
        stage_updates, wall0 = meta["stage_updates"], meta["wall_s"]
        history = [tuple(h) for h in meta["sr_history"]]
        # rows from before a --final-kl-anneal given on this resume had the constant target
        _truncate_csv(run / "metrics.csv", update, metric_keys(cfg), fill={"target_kl": cfg.ppo.target_kl})
        print(f"resumed {run} at update {update} ({agent_steps} agent-steps, stage {stage.name})", flush=True)
    else:
        if warm is not None:
            _note_warm_start(run, warm)
        runner = stage.trainer.init(jax.random.fold_in(key, stage_idx),
                                    params=None if warm is None else jax.tree.map(jnp.asarray, warm.params))
        if cfg.init_log_std != 0.0:
            runner = runner.replace(params=with_log_std(runner.params, cfg.init_log_std))
        (run / "config.json").write_text(json.dumps(
            {"train": cfg.to_dict(), "env": stage.env_config.to_dict()}, indent=2, default=str))
        _truncate_csv(run / "metrics.csv", 0, metric_keys(cfg))
    cmd = command or " ".join(shlex.quote(a) for a in ["python", "-m", "lstp_jax.train"] + sys.argv[1:])
    with open(run / "command.txt", "a") as f:
        f.write(cmd + "\n")
    if cfg.compute_dtype == "auto":
        print(f"compute_dtype auto: {stage.compute_dtype} matmuls on this machine", flush=True)
    if len(devices) > 1:
        runner = shard_runner(runner, devices)

    tb = None
    if cfg.tensorboard:
        try:
            from tensorboardX import SummaryWriter
            tb = SummaryWriter(str(run / "tb"))
        except ImportError:
            tb = None
    bar = None
    if cfg.progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=cfg.total_steps, initial=min(agent_steps, cfg.total_steps), unit="step",
                   unit_scale=True, dynamic_ncols=True, desc=stage.name)

    def meta_now() -> dict:
        env_d = stage.env_config.to_dict()
        return {"policy": cfg.policy, "net_kwargs": stage.net_kwargs, "env_config": env_d,
                "train_config": cfg.to_dict(), "config_hash": ckpt_mod.config_hash(env_d),
                "update": update, "agent_steps": agent_steps, "step": agent_steps,
                "stage_index": stage_idx, "stage": stage.name, "stage_updates": stage_updates,
                "sr_history": history[-cfg.advance_window:], "wall_s": wall0 + (time.time() - t_start),
                "machine": f"{platform.node()} {platform.machine()} {os.cpu_count()} cpu, jax "
                           f"{jax.__version__} {jax.default_backend()} x{len(devices)}"}

    teacher, teacher_at, teacher_arrays = None, None, None
    if cfg.teacher_coef > 0:
        from .teacher import TeacherBuffer
        t_cfg = cfg.env_config(cfg.teacher_stage)
        teacher = TeacherBuffer(t_cfg, stage.net, cfg.teacher_samples, cfg.teacher_episodes,
                                rollout_steps=min(400, t_cfg.episode.max_steps))
        key_teacher = jax.random.fold_in(key, 7_000_001)

    t_start = time.time()
    csv_path = run / "metrics.csv"
    saved = None
    try:
        while agent_steps < cfg.total_steps:
            if teacher is not None and (teacher_at is None or update - teacher_at >= cfg.teacher_every):
                got = teacher.refresh(jax.device_get(runner.params), jax.random.fold_in(key_teacher, update))
                teacher_at, teacher_arrays = update, teacher.arrays()
                msg = (f"teacher: {got['samples']} samples at update {update} (the policy's {cfg.teacher_episodes} "
                       f"{cfg.teacher_stage} scenes: {got['arrived']:.2f} arrived, {got['collided']:.2f} collided), "
                       f"{teacher.filled} kept")
                (bar.write if bar is not None else print)(msg)
            t0 = time.time()
            kl_scale = kl_scale_at(cfg, agent_steps)
            runner, metrics = stage.trainer.update_chunk(runner, cfg.chunk_updates, teacher_arrays,  # None: PPO alone
                                                         kl_scale)
            metrics = jax.device_get(metrics)
            dt = time.time() - t0
            n = cfg.chunk_updates
            for i in range(n):
                m = {k: float(v[i]) for k, v in metrics.items()}
                if not m.pop("finite") or not all(math.isfinite(v) for v in m.values()):
                    bad = [k for k, v in m.items() if not math.isfinite(v)]
                    raise FloatingPointError(
                        f"non-finite training state at update {update + 1} (metrics {bad or 'params'}); "
                        f"the last good checkpoint is in {run / 'checkpoints'} — lower --ppo.lr or check the config")
                update += 1
                stage_updates += 1
                agent_steps += stage.steps_per_update
                # curriculum signal: arrivals / (arrivals + collisions), or whole agent-trials; a
                # scene re-draw at T_max cuts agent-episodes that did not fail: left out of both
                if cfg.curriculum_signal == "trials":
                    history.append((m["trial_success"], m["trial_end"]))
                else:
                    history.append((m["SR"] * m["episodes"], (m["SR"] + m["CR"]) * m["episodes"]))
                m["trial_SR"] = m["trial_success"] / max(1.0, m["trial_end"])
                win = history[-cfg.advance_window:]
                rolling = sum(a for a, _ in win) / max(1.0, sum(e for _, e in win))
                row = dict(m, update=update, agent_steps=agent_steps, stage=stage_idx, rolling_SR=rolling,
                           steps_per_s=stage.steps_per_update * n / dt, wall_s=wall0 + time.time() - t_start)
                if teacher is not None:
                    row["teacher_samples"] = teacher.filled
                if cfg.final_kl_anneal > 0:
                    row["target_kl"] = cfg.ppo.target_kl * kl_scale
                _append_csv(csv_path, row, metric_keys(cfg))
                if tb is not None:
                    for k in metric_keys(cfg):
                        if k in row and k not in ("update", "agent_steps"):
                            tb.add_scalar(k, row[k], agent_steps)
                if progress_fn is not None:
                    progress_fn(row)
            if bar is not None:
                bar.update(min(stage.steps_per_update * n, cfg.total_steps - bar.n))
                bar.set_postfix(SR=f"{row['SR']:.2f}", roll=f"{row['rolling_SR']:.2f}", ret=f"{row['return']:.2f}",
                                sps=f"{row['steps_per_s']:.0f}", refresh=False)
            # curriculum
            win_eps = sum(e for _, e in history[-cfg.advance_window:])
            ready = (stage_updates >= cfg.min_stage_updates and len(history) >= cfg.advance_window
                     and win_eps > 0 and rolling >= cfg.advance_sr)
            forced = cfg.max_stage_updates > 0 and stage_updates >= cfg.max_stage_updates
            if cfg.curriculum and stage_idx + 1 < len(cfg.stages) and (ready or forced):
                stage_idx += 1
                why = f">= {cfg.advance_sr}" if ready else f"< {cfg.advance_sr} but {stage_updates} updates (forced)"
                msg = (f"curriculum: rolling SR {rolling:.3f} {why} -> stage {cfg.stages[stage_idx]} "
                       f"at update {update} ({agent_steps} agent-steps)")
                (bar.write if bar is not None else print)(msg)
                with open(run / "curriculum.log", "a") as f:
                    f.write(msg + "\n")
                params, opt_state = jax.device_get((runner.params, runner.opt_state))
                stage = _Stage(cfg, cfg.stages[stage_idx])
                runner = stage.trainer.init(jax.random.fold_in(key, stage_idx), params=params, opt_state=opt_state)
                if len(devices) > 1:
                    runner = shard_runner(runner, devices)
                stage_updates, history = 0, []
                if bar is not None:
                    bar.set_description(stage.name)
            if update % cfg.checkpoint_every == 0 or agent_steps >= cfg.total_steps:
                saved = ckpt_mod.save(run, update, runner.params, runner, meta_now(), keep=cfg.keep_checkpoints)
    finally:
        if bar is not None:
            bar.close()
        if tb is not None:
            tb.close()
    if saved is not None:
        print(f"saved {saved}", flush=True)
        if cfg.average_last and agent_steps >= cfg.total_steps:
            cks = ckpt_mod.complete_checkpoints(run)[-cfg.average_last:]
            if (run / "average").exists():
                shutil.rmtree(run / "average")
            avg = ckpt_mod.average(cks, run / "average")
            print(f"saved {avg} (the weight average of the last {len(cks)} checkpoints)", flush=True)
    return run


RUN_FILES = ("config.json", "metrics.csv", "command.txt", "curriculum.log", "checkpoints", "tb", "imitation", "average")
"""What ``train`` writes into a run folder (and ``--overwrite`` deletes)."""


class RunExistsError(ValueError):
    """A fresh training run into a folder that already holds one."""


def run_files(run: str | Path) -> list[str]:
    """The ``RUN_FILES`` present in ``run`` (empty for a new or empty folder)."""
    return [n for n in RUN_FILES if (Path(run) / n).exists()]


def _remove_run_files(run: Path, names: list[str]) -> None:
    """Delete these run files (``--overwrite``)."""
    for name in names:
        shutil.rmtree(run / name) if (run / name).is_dir() else (run / name).unlink()


def _warm_start_policy(cfg: TrainConfig, stage: "_Stage", path: str | Path | None = None):
    """The checkpoint of ``--init-params`` (or of ``path``, the ``dagger`` clone; None without
    either), checked against this run's network (``train`` notes it in the run's ``curriculum.log``)."""
    path = cfg.init_params if path is None else path
    if not path:
        return None
    pol = ckpt_mod.load(path)
    if pol.policy != cfg.policy or dict(pol.net_kwargs) != dict(stage.net_kwargs):
        raise ValueError(f"--init-params {str(path)!r}: its network ({pol.policy}, {pol.net_kwargs}) differs "
                         f"from this run's ({cfg.policy}, {stage.net_kwargs})")
    return pol


def _note_warm_start(run: Path, pol) -> None:
    with open(run / "curriculum.log", "a") as f:
        f.write(f"warm start from {pol.path} (update {pol.meta.get('update')}, "
                f"{pol.meta.get('agent_steps')} agent-steps, stage {pol.meta.get('stage')})\n")


def with_log_std(params, value: float):
    """``params`` with the policy's log-std parameter set to ``value`` (every action dim)."""
    inner = dict(params["params"])
    if "log_std" not in inner:
        raise ValueError("the network has no top-level 'log_std' parameter")
    inner["log_std"] = jnp.full_like(inner["log_std"], value)
    return {**params, "params": inner}


def load_saved_config(run: str | Path) -> TrainConfig:
    """The TrainConfig a run folder was started with (for --resume)."""
    p = Path(run) / "config.json"
    if not p.is_file():
        raise FileNotFoundError(f"--resume {str(run)!r}: no config.json there (not a run folder)")
    return dataclasses.replace(TrainConfig.from_dict(json.loads(p.read_text())["train"]), resume=str(run),
                               overwrite=False)


def metrics_rows(path: Path, update: int) -> list[dict]:
    """The rows of a run's ``metrics.csv`` up to and including ``update``."""
    with open(path, newline="") as f:
        return [r for r in csv.DictReader(f) if int(float(r["update"])) <= update]


def write_metrics(path: Path, rows: list[dict], keys: tuple[str, ...] = METRIC_KEYS) -> None:
    """Write ``rows`` as a metrics CSV (the ``keys`` columns: ``METRIC_KEYS`` unless given)."""
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)


def _truncate_csv(path: Path, update: int, keys: tuple[str, ...] = METRIC_KEYS, fill: dict | None = None) -> None:
    """Keep the header and the rows up to ``update`` (resume) or start a new file; ``fill``: the values of
    columns the kept rows lack (a resume that adds a column, e.g. ``--final-kl-anneal`` on a run without it)."""
    rows = metrics_rows(path, update) if update > 0 and path.is_file() else []
    for r in rows:
        for k, v in (fill or {}).items():
            if r.get(k) in (None, ""):
                r[k] = v
    write_metrics(path, rows, keys)


def _append_csv(path: Path, row: dict, keys: tuple[str, ...] = METRIC_KEYS) -> None:
    with open(path, "a", newline="") as f:
        csv.DictWriter(f, fieldnames=keys, extrasaction="ignore").writerow(row)


DEMO = dict(control_hz=15.0, max_steps=625, total_steps=122_880)
"""The embedded default run (``--recipe demo``, the recipe used without ``--recipe``): LSTP-Net
on single-5 at a 15 Hz control rate with the same 41.7 s episode limit as SPEC's 2500 steps at
60 Hz; a few minutes on a 2-core CPU."""


RECIPES: dict[str, dict] = {
    "demo": DEMO,
    "spec": {},
    "lstp-nav-ppo": dict(
        control_hz=15.0, max_steps=625,  # the spec's 41.7 s episode at 15 Hz (docs/training-log.md)
        # multi-10-swap: multi-10's world, half of its scenes circle swaps (attempt 15: +11.7 points on
        # table2-orig against multi-10 at the same budget)
        stages=("single-5", "single-15", "single-30", "multi-10-swap"), advance_sr=0.8, advance_window=20,
        min_stage_updates=20, max_stage_updates=150, curriculum_signal="trials",
        num_envs=128, num_envs_multi=16, stagger_resets=True,  # many scenes per update, spread re-draws
        init_log_std=-1.0, reward_calibration="calibrated",
        # float32 matmuls, as every recorded run (attempts 15-28): `auto` would pick bfloat16 on a CPU with
        # native bfloat16, 1.2x faster there but a different, unmeasured training (training log, attempt 28)
        compute_dtype="float32",
        ppo=PPOConfig(rollout_len=32, ent_coef=0.0),  # with the KL-adaptive step size (SPEC §8)
        # 2.5 M agent-steps: 70-105 min per run with two runs at once on the 2-core CPU (attempts 16,
        # 18: 470-720 agent-steps/s each), inside the 2.5 h budget of one run and its evaluation
        total_steps=2_500_000, checkpoint_every=10, keep_checkpoints=5,
    ),
}
"""Named training recipes: ``TrainConfig`` fields on top of its defaults (``--recipe NAME``).
``demo``: the embedded default (used when ``--recipe`` is not given); ``spec``: the
``TrainConfig`` defaults, i.e. the spec's; ``lstp-nav``: LSTP-Net through the curriculum after a
DAgger warm start from the planner expert (attempt 18: +15.8 points on table2-orig and +6.4 on
table1 against ``lstp-nav-ppo``, screening means of two seeds), PPO's step size starting at 1e-5
(attempt 24: the first update after the warm start keeps KL 0.006-0.008 instead of 1.7-12.9), the
scan read on a log scale (attempt 32) and the stall clock as an input (attempt 34: the first pair to
pass the screening rule, seed 3 means table1 73.2 / table2-orig 82.1 against bars 69.4 / 62.9), the goal
term on the geodesic distance (attempts 40-41) and the last stage's swap on an 8 m circle outside the
field, ``multi-10-swap-r8`` (attempt 44: the second pair to pass it, on attempt 41's stricter bars, tails
table1 78.7 / table2-orig 81.7 against 74.3 / 75.3);
``lstp-nav-ppo``: the curriculum with pure PPO from a random network, as the paper trains
(``lstp-nav`` before attempt 18), with the spec's linear scan and no stall clock. What each
setting is for and the experiments behind it are in docs/training-log.md."""
RECIPES["lstp-nav"] = dict(RECIPES["lstp-nav-ppo"], warm_start="dagger",
                           ppo=dataclasses.replace(RECIPES["lstp-nav-ppo"]["ppo"], lr=1e-5),
                           range_encoding="log", stall_input=True,
                           # attempt 44 (session 33): the goal term on the geodesic distance and the
                           # swap's circle at 8 m, after a run-up outside the clutter
                           goal_progress="geodesic",
                           stages=("single-5", "single-15", "single-30", "multi-10-swap-r8"))


def main(argv: list[str] | None = None) -> None:
    import tyro
    argv = sys.argv[1:] if argv is None else argv
    desc = __doc__.split("\n\n")[0]
    if not [a for a in argv if a != "--overwrite"]:
        print("no arguments: running the embedded default (--recipe demo: LSTP-Net, single-5, 15 Hz, "
              f"{DEMO['total_steps']:,} agent-steps) into runs/default", flush=True)
    cfg = tyro.cli(TrainConfig, args=argv, description=desc)
    use_compilation_cache()
    if not cfg.resume:  # the flags start from a recipe (demo unless --recipe says otherwise)
        name = cfg.recipe or "demo"
        if name not in RECIPES:
            print(f"error: --recipe {name!r} is unknown; allowed: {', '.join(RECIPES)}", file=sys.stderr)
            raise SystemExit(2)
        base = dataclasses.replace(TrainConfig(), **RECIPES[name], recipe=name)
        cfg = tyro.cli(TrainConfig, args=argv, default=base, description=desc)
    if cfg.resume:
        # the run's saved config, with the flags given now on top of it
        try:
            saved = load_saved_config(cfg.resume)
        except (FileNotFoundError, ValueError) as e:
            print(f"error: {e}", file=sys.stderr)
            raise SystemExit(2)
        cfg = tyro.cli(TrainConfig, args=argv, default=saved, description=desc)
    try:
        train(cfg, command=" ".join(shlex.quote(a) for a in ["python", "-m", "lstp_jax.train"] + argv))
    except RunExistsError as err:
        msg = str(err)
        if not argv:  # the README's first command, run a second time
            msg = (f"{cfg.out} already holds a run (a previous `python -m lstp_jax.train`); evaluate it with "
                   f"`python -m lstp_jax.evaluate {cfg.out}`, continue it with `python -m lstp_jax.train --resume "
                   f"{cfg.out}`, or run the default again from scratch with `python -m lstp_jax.train --overwrite` "
                   f"(deletes its run files)")
        print(f"error: {msg}", file=sys.stderr)
        raise SystemExit(2)
    except (ValueError, FileNotFoundError, ckpt_mod.CheckpointError, FloatingPointError) as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2)


if __name__ == "__main__":
    main()
