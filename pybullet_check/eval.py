"""``python -m pybullet_check.eval CKPT``: a checkpoint's SR / CR / TR / AS in PyBullet beside the surrogate.

::

    python -m pybullet_check.eval CKPT|orca [--protocol table1|table2|table1-orig|table2-orig] [--episodes N] [--seed S]
        [--scenario PATH] [--max-steps N] [--surrogate-dynamics default|calibrated] [--json OUT]
        [--no-progress]

Both simulators run the SAME scenes: episode e of seed S is the scene that
``lstp_jax.evaluate`` draws for it (``lstp_jax.protocols.episode_keys`` / ``sample_scenes``), or the ``--scenario``
JSON file for every episode. The surrogate side is ``lstp_jax.evaluate.evaluate_policy``; the
PyBullet side is
``run_bullet_episode``: the scene rebuilt by ``pybullet_check.world.BulletWorld``, LiDAR by one
``rayTestBatch`` per control step, and exactly the surrogate's observation / action path:

* observation: the frame stack (``lstp_jax.sensor.fill_frames`` / ``push_frame``, the first scan
  repeated at the start), goal features (``lstp_jax.sensor.goal_features`` of PyBullet's true
  pose) and the measured (v, w) of the base velocity (forward speed along the heading, yaw rate);
  the LiDAR noise of the checkpoint's config;
* action: the deterministic Gaussian mean -> ``lstp_jax.dynamics.command_from_action`` -> clipped
  (v, w) -> wheel targets (v -+ w L/2) / r under VELOCITY_CONTROL with the torque limit;
  ``orca``: ``lstp_jax.orca.orca_command`` on PyBullet's true positions, yaws, base velocities,
  goals and the exact obstacle footprints;
* events, per agent, after every control step: collision = clearance (``lstp_jax.geometry.clearance``
  of the true poses against the footprints and every other robot) below
  ``reward.collision_distance`` (0.01 m) OR a PyBullet contact point with an obstacle or a robot;
  success = within ``reward.arrival_radius`` of the goal and not collided; trap = still running
  at T_max (``criterion`` / ``scan_delay`` / ``world_kwargs`` of ``run_bullet_episode`` switch
  one thing at a time for experiments, see ``benchmarks/fidelity_gap.py``). A finished agent
  freezes (``BulletWorld.freeze``: wheel targets 0 + a fixed
  constraint) and stays in the scene as a static disk; its frames stop updating, its velocity
  feature is 0 -- as ``NavEnv`` in evaluation mode.

What each collision hit, in both simulators: the surrogate's step info (``lstp_jax.env.contact_info``:
the nearest robot disk or footprint at the collision, the relative velocity and the contact
bearing) and, in PyBullet, the same geometry on the true poses when the clearance fired, else the
deepest contact point (``classify_bullet_hits``). The records carry it (``surrogate_hit`` /
``pybullet_hit``: kind robot / obstacle / wall, index of the other robot or the obstacle's slot,
speed and closing speed in m/s, bearing in degrees, step, time); the command prints a table of
the collision kinds per simulator and the paired table of outcomes with collisions named by
what they hit.

``--surrogate-dynamics calibrated`` runs the surrogate side with ``pybullet_check/calibrated.json``
(``calibrated_config`` of the checkpoint's config) instead of the checkpoint's own dynamics.

Episodes: by default the number giving 200 agent-trials (table1: 200, table2: 20). The table
reports both simulators' SR / CR / TR (95 % Wilson intervals) and AS, the gap (PyBullet minus
surrogate) per metric, and the paired agreement (fraction of agent-trials with the same outcome
in both; the outcome confusion matrix is in the JSON). A missing or broken checkpoint (or
scenario file) is an error with exit code 2 before any work starts.
"""
from __future__ import annotations

import dataclasses
import math
import shlex
import sys
import time
from functools import partial
from pathlib import Path
from typing import Annotated, Callable, ClassVar, Literal, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import tyro

from export.runtime import StallClock
from lstp_jax import metrics, sensor
from lstp_jax.checkpoint import CheckpointError
from lstp_jax.cli import bad_counts, cli_fail, code_version, parse, write_json
from lstp_jax.config import Config, preset
from lstp_jax.dynamics import command_from_action
from lstp_jax.evaluate import evaluate_policy
from lstp_jax.env import HIT_KINDS, contact_info
from lstp_jax.geometry import clearance
from lstp_jax.metrics import OUTCOMES, fmt_number, outcomes_from_flags
from lstp_jax.policies import PolicySpec, resolve_policy
from lstp_jax.protocols import EVAL_SEED_BASE, PROTOCOLS, episode_keys, eval_config, get_protocol, sample_scenes
from lstp_jax.types import WALL_SHAPE_ID, Scene

from .robot import RobotParams

PYBULLET_MISSING = ("pybullet is not installed; this command needs the pybullet extra: "
                    "pip install -e '.[pybullet]' (in the repository root)")
try:
    from .world import BulletWorld
    _PYBULLET_ERROR = None
except ModuleNotFoundError as _e:  # the extra is optional: say so in --help and in one line
    if _e.name != "pybullet":
        raise
    BulletWorld = None
    _PYBULLET_ERROR = PYBULLET_MISSING

DEFAULT_TRIALS = 200


@dataclasses.dataclass(frozen=True)
class PybulletEvalConfig:
    """``python -m pybullet_check.eval CKPT``: every field is a flag (the defaults of ``evaluate`` too)."""

    checkpoint: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="CKPT")]
    """run folder, checkpoint folder, or 'orca'"""
    protocol: Literal[tuple(sorted(PROTOCOLS))] = "table2"  # type: ignore[valid-type]
    """the evaluation protocol (lstp_jax.protocols.PROTOCOLS)"""
    episodes: Optional[int] = None
    """episodes (None: DEFAULT_TRIALS = 200 agent-trials: table1 200, table2 20; with --scenario 1)"""
    seed: int = 0
    """evaluation seed (the scenes of lstp_jax.evaluate)"""
    scenario: Optional[str] = None
    """a scenario JSON file used for every episode"""
    max_steps: Optional[int] = None
    """T_max in 60 Hz steps (None: 2500)"""
    json: Optional[str] = None
    """write the comparison and per-trial records here"""
    surrogate_dynamics: Literal["default", "calibrated"] = "default"
    """the surrogate's actuator / slip parameters: the checkpoint's own (default) or pybullet_check/calibrated.json"""
    workers: int = 1
    """PyBullet episodes run in this many processes at once (each on one core; the results do not
    depend on it: episode e draws its noise from its own stream)"""
    no_progress: bool = False
    """no progress bar"""


_D = PybulletEvalConfig  # the defaults of evaluate are the command line's


class EvalError(RuntimeError):
    """A checkpoint, scenario or argument that cannot be used (exit code 2)."""


# ------------------------------------------------------------------------------------------
# policies and scenes
# ------------------------------------------------------------------------------------------
def load_policy(name: str) -> PolicySpec:
    """``orca`` or a run / checkpoint folder; raises EvalError naming the path."""
    if name.lower() in ("orca", "nh-orca"):
        return resolve_policy("orca")
    if not Path(name).exists():
        raise EvalError(f"checkpoint {name!r} does not exist")
    try:
        return resolve_policy(Path(name))
    except (CheckpointError, ValueError, TypeError) as e:
        raise EvalError(f"cannot load checkpoint {name!r}: {e}") from None


def episode_scenes(cfg: Config, seed: int, episodes: int, scenario: str | None) -> list[Scene]:
    """The scenes of episodes 0..episodes-1 (those ``lstp_jax.evaluate`` uses), unbatched."""
    if scenario is not None:
        from lstp_jax.scenario import load_scene
        sc = load_scene(scenario, cfg)
        return [sc] * episodes
    keys = episode_keys(seed, list(range(episodes)))
    scenes, _ = sample_scenes(cfg, keys)
    return [jax.tree.map(lambda x: x[i], scenes) for i in range(episodes)]


@dataclasses.dataclass(frozen=True)
class BlindActor:
    """An actor that never reads its LiDAR frames (NH-ORCA acts on the true positions and
    velocities): ``run_bullet_episode`` skips PyBullet's scans for it, about 80 % of a control
    step's cost (docs/fidelity.md, Speed), and passes frames of max range instead. The scans'
    noise is the episode's only use of its random stream, so the outcomes are the same as with
    the scans (``tests/test_pybullet.py``)."""

    act: Callable
    reads_scan: ClassVar[bool] = False

    def __call__(self, *args):
        return self.act(*args)


@dataclasses.dataclass(frozen=True)
class StallActor:
    """The actor of a network trained with ``--stall-input``: ``run_bullet_episode`` passes it a
    ninth argument, each robot's stall clock in seconds, kept as the surrogate keeps it
    (``lstp_jax.env``: restarted whenever the goal distance falls ``lidar.stall_progress`` below
    its value at the last restart, stopped once the robot's trial has ended)."""

    act: Callable
    reads_stall: ClassVar[bool] = True

    def __call__(self, *args):
        return self.act(*args)


def make_bullet_actor(policy: PolicySpec, cfg: Config) -> Callable:
    """``act(frames (A,F,B), vel (A,2), pos, yaw, vxy, goal, active, obstacles) -> cmd (A, 2)``
    physical (v, w), jitted; the goal features are ``lstp_jax.sensor.goal_features`` of (pos, yaw).
    NH-ORCA's is a ``BlindActor`` (no scans needed)."""
    rb, gclip = cfg.robot, cfg.lidar.goal_clip
    if policy.kind == "orca":
        from lstp_jax.orca import OrcaConfig, orca_command
        ocfg = policy.orca if policy.orca is not None else OrcaConfig(time_step=rb.dt)

        @jax.jit
        def act_orca(frames, vel, pos, yaw, vxy, goal, active, obstacles):
            return orca_command(pos, yaw, vxy, goal, active, obstacles, rb.radius, rb.v_max, rb.w_max, ocfg)

        return BlindActor(act_orca)
    net = policy.net
    params = jax.device_put(policy.params)
    @jax.jit
    def act_net(frames, vel, pos, yaw, vxy, goal, active, obstacles, *stall):  # stall: a StallActor's clock (A,)
        state = jnp.concatenate([sensor.goal_features(pos, yaw, goal, gclip), vel, *(s[:, None] for s in stall)], -1)
        mean, _, _ = net.apply(params, frames, state)
        return command_from_action(mean, rb.v_max, rb.w_max)

    return StallActor(act_net) if net.stall_input else act_net


# ------------------------------------------------------------------------------------------
# one PyBullet episode
# ------------------------------------------------------------------------------------------
@partial(jax.jit, static_argnums=2)
def _clearance(pos, obstacles, radius):
    c_obs, c_rob = clearance(pos, obstacles, radius)
    return jnp.minimum(c_obs, c_rob)


@partial(jax.jit, static_argnums=4)
def _contact_info(pos, yaw, vxy, obstacles, radius):
    return contact_info(pos, yaw, vxy, obstacles, radius)


CRITERIA = ("both", "clearance", "contact")
"""PyBullet collision criteria: clearance < ``reward.collision_distance`` OR a contact point
(``both``, the default), only the clearance (the surrogate's criterion), only contact points."""

HIT_NUMBERS = ("speed", "closing_speed", "bearing_deg", "gap", "depth")


def _no_bullet_hits(a: int) -> dict:
    h = {"kind": np.full(a, "none", dtype=object), "index": np.full(a, -1, np.int64),
         "via": np.full(a, "", dtype=object)}
    h.update({k: np.zeros(a) for k in HIT_NUMBERS})
    return h


def classify_bullet_hits(hit: np.ndarray, clr: np.ndarray, contacts: list, pos: np.ndarray, yaw: np.ndarray,
                         vxy: np.ndarray, scene: Scene, radius: float, collision_distance: float) -> dict:
    """What each robot of ``hit`` (A,) hit, as ``NavEnv``'s step info says it (``lstp_jax.env.contact_info``).

    Where the clearance ``clr`` is below ``collision_distance`` the geometric answer on the
    true poses is used (the nearest footprint or robot disk, as the surrogate), otherwise the
    deepest PyBullet contact point of ``contacts`` (``BulletWorld.contacts``). ``vxy`` (A, 2):
    the world-frame velocities at the start of the step (the approach velocities; 0 for frozen
    robots). Returns (A,) arrays: ``kind`` ("none", "robot", "obstacle", "wall"), ``index`` (the
    other robot, or the obstacle's slot in ``scene.obstacles``), ``speed``, ``closing_speed``
    (m/s), ``bearing_deg`` (in the robot's frame, 0 ahead, > 0 left), ``gap`` (m, the
    clearance), ``depth`` (m, the contact's penetration, 0 without one) and ``via``
    ("clearance", "contact" or "both": what detected it)."""
    a = len(hit)
    out = _no_bullet_hits(a)
    if not np.any(hit):
        return out
    f32 = lambda x: jnp.asarray(np.asarray(x, np.float32))
    geo = {k: np.asarray(v) for k, v in _contact_info(f32(pos), f32(yaw), f32(vxy), scene.obstacles, radius).items()}
    slots = np.nonzero(np.asarray(scene.obstacles.valid))[0]
    shapes = np.asarray(scene.obstacles.shape)
    for i in np.nonzero(hit)[0]:
        cp = contacts[i]
        by_clr = clr[i] < collision_distance
        out["via"][i] = "both" if by_clr and cp is not None else ("clearance" if by_clr else "contact")
        out["gap"][i] = float(clr[i])
        out["depth"][i] = cp["depth"] if cp is not None else 0.0
        if by_clr or cp is None:
            out["kind"][i] = HIT_KINDS[int(geo["kind"][i])]
            out["index"][i] = int(geo["index"][i])
            out["speed"][i] = float(geo["speed"][i])
            out["closing_speed"][i] = float(geo["closing_speed"][i])
            out["bearing_deg"][i] = math.degrees(float(geo["bearing"][i]))
            continue
        if cp["kind"] == "robot":
            j = cp["index"]
            out["kind"][i], out["index"][i] = "robot", j
            rel = vxy[i] - vxy[j]
        else:
            slot = int(slots[cp["index"]]) if 0 <= cp["index"] < len(slots) else -1
            out["kind"][i] = "wall" if slot >= 0 and shapes[slot] == WALL_SHAPE_ID else "obstacle"
            out["index"][i] = slot
            rel = np.asarray(vxy[i], np.float64)
        d = np.asarray(cp["point"]) - pos[i]
        dn = max(float(np.linalg.norm(d)), 1e-9)
        out["speed"][i] = float(np.linalg.norm(rel))
        out["closing_speed"][i] = float(rel @ d / dn)
        b = math.atan2(d[1], d[0]) - yaw[i]
        out["bearing_deg"][i] = math.degrees(math.atan2(math.sin(b), math.cos(b)))
    return out


def run_bullet_episode(scene: Scene, cfg: Config, actor: Callable, rng: np.random.Generator,
                       params: RobotParams = RobotParams(), max_steps: int | None = None,
                       record: bool = False, step_callback: Callable[[int], None] | None = None,
                       criterion: str = "both", scan_delay: int = 0, world_kwargs: dict | None = None) -> dict:
    """Run one evaluation episode in PyBullet; returns per-agent ``arrived``, ``collided``,
    ``steps`` (A,), ``hit`` (``classify_bullet_hits``' arrays: what each collision hit, when,
    how fast) and, with ``record``, the trajectory ``path`` (T+1, A, 2).

    One-change switches (the defaults are the harness as documented): ``criterion`` (``CRITERIA``),
    ``scan_delay`` (0: the frame pushed at a step is the scan at its end, as the surrogate; 1:
    the scan taken one control step earlier, a one-step LiDAR latency) and ``world_kwargs``
    (``BulletWorld``'s ``physics_hz``, ``solver_iterations``, ``settle_steps``)."""
    if criterion not in CRITERIA:
        raise ValueError(f"criterion {criterion!r} is invalid; allowed: {', '.join(CRITERIA)}")
    if scan_delay not in (0, 1):
        raise ValueError(f"scan_delay {scan_delay!r} is invalid; allowed: 0, 1")
    t_max = cfg.episode.max_steps if max_steps is None else int(max_steps)
    rb, rw, lid = cfg.robot, cfg.reward, cfg.lidar
    world = BulletWorld(scene, cfg, params, **(world_kwargs or {}))
    try:
        a = world.num_agents
        obstacles = scene.obstacles
        goal = np.asarray(scene.goal, np.float64)
        goal32 = goal.astype(np.float32)
        f32 = lambda x: np.asarray(x, np.float32)
        pos, yaw = world.poses()
        noisy = lid.noise_std > 0 or lid.dropout > 0
        blank = None if getattr(actor, "reads_scan", True) else np.full((a, lid.beam_count), lid.max_range, np.float64)

        def scan(pos, yaw):  # a BlindActor gets frames of max range, no rays cast
            return world.scan(rng if noisy else None, pos, yaw) if blank is None else blank

        z = scan(pos, yaw)
        frames = np.repeat(z[:, None], lid.history, axis=1)  # the scan history; the stack is every stride-th
        vel = np.zeros((a, 2))
        vxy = np.zeros((a, 2))
        active = np.ones(a, bool)
        arrived = np.zeros(a, bool)
        collided = np.zeros(a, bool)
        steps = np.zeros(a, np.int32)
        hits = _no_bullet_hits(a)
        path = [pos.copy()] if record else None
        z_prev = z
        reads_stall = getattr(actor, "reads_stall", False)
        clock = StallClock(lid.stall_progress, rb.dt)  # a StallActor's input, kept as lstp_jax.env keeps it
        stall = clock.update(np.linalg.norm(goal - pos, axis=-1))
        for t in range(t_max):
            stack = f32(sensor.stack_of(frames, lid.frame_stride))
            extra = (f32(stall),) if reads_stall else ()
            cmd = np.asarray(actor(stack, f32(vel), f32(pos), f32(yaw), f32(vxy), goal32, active, obstacles, *extra),
                             np.float64)
            cmd = np.where(active[:, None], cmd, 0.0)
            world.step(cmd)
            pos, yaw = world.poses()
            vxy_new, vel_new = world.velocities(yaw)
            clr = np.asarray(_clearance(f32(pos), obstacles, rb.radius))
            cps = world.contacts()
            contact = np.array([c is not None for c in cps], bool)
            by_clr = clr < rw.collision_distance
            hit = active & ({"both": by_clr | contact, "clearance": by_clr, "contact": contact}[criterion])
            if hit.any():
                h = classify_bullet_hits(hit, clr, cps, pos, yaw, vxy, scene, rb.radius,
                                         rw.collision_distance if criterion != "contact" else -math.inf)
                for k in hits:
                    hits[k] = np.where(hit, h[k], hits[k])
            dist = np.linalg.norm(goal - pos, axis=-1)
            stall = clock.update(dist, active)
            arr = active & (dist < rw.arrival_radius) & ~hit
            steps = steps + active.astype(np.int32)
            collided |= hit
            arrived |= arr
            z = scan(pos, yaw)
            z_push = z if scan_delay == 0 else z_prev
            z_prev = z
            frames = np.where(active[:, None, None], np.concatenate([frames[:, 1:], z_push[:, None]], 1), frames)
            vel = np.where(active[:, None], vel_new, 0.0)
            vxy = np.where(active[:, None], vxy_new, 0.0)
            done_now = hit | arr
            for i in np.nonzero(done_now)[0]:
                world.freeze(int(i))
            active = active & ~done_now
            if record:
                path.append(pos.copy())
            if step_callback is not None:
                step_callback(t)
            if not active.any():
                break
        out = {"arrived": arrived, "collided": collided, "steps": steps, "hit": hits}
        if record:
            out["path"] = np.stack(path)
        return out
    finally:
        world.close()


def bullet_rng(seed: int, episode: int, noise_offset: int = 0) -> np.random.Generator:
    """The PyBullet side's noise stream of one episode (LiDAR noise): a function of the evaluation
    seed and the episode alone, so that episodes can run in any order or process."""
    return np.random.default_rng([EVAL_SEED_BASE + seed + noise_offset, episode])


_WORKER: dict = {}
"""A worker process's actor and settings (``_init_worker``)."""


def exit_with_parent(poll_s: float = 1.0) -> None:
    """In a worker process: exit as soon as the process that started it is gone (killed by any
    signal, SIGKILL included, so it never ran its pool's shutdown). A daemon thread polls the
    parent's pid every ``poll_s`` seconds; without it an interrupted ``--workers`` run leaves its
    workers running their episodes to the end."""
    import os
    import threading
    import time
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll_s)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def _init_worker(policy: PolicySpec, cfg: Config, robot: RobotParams, options: dict) -> None:
    exit_with_parent()
    _WORKER.update(actor=make_bullet_actor(policy, cfg), cfg=cfg, robot=robot, options=options)


def _worker_episode(task: tuple) -> tuple[int, dict]:
    e, scene, seed, noise_offset = task
    w = _WORKER
    return e, run_bullet_episode(scene, w["cfg"], w["actor"], bullet_rng(seed, e, noise_offset), w["robot"],
                                 **w["options"])


def bullet_results(policy: PolicySpec, cfg: Config, scenes: Sequence[Scene], seed: int,
                   robot: RobotParams = RobotParams(), bullet_options: dict | None = None, workers: int = 1,
                   noise_offset: int = 0, on_episode: Callable[[int, dict], None] | None = None) -> dict:
    """``run_bullet_episode`` on every scene: per-trial (E, A) ``arrived`` / ``collided`` / ``steps``,
    ``hit`` (with PyBullet's ``gap`` / ``depth`` / ``via``), ``dt`` and ``control_steps``.

    ``workers > 1`` runs the episodes in that many spawned processes (PyBullet and the actor are
    single-threaded, so on an idle machine the wall time divides by about ``workers``); the results
    are the same as with one, because each episode's noise is ``bullet_rng(seed, e)``.
    ``on_episode(e, result)`` is called as each episode finishes (in completion order)."""
    if not isinstance(workers, int) or workers < 1:
        raise EvalError(f"workers = {workers!r} is invalid; allowed: an integer >= 1")
    a = cfg.world.num_agents
    n = len(scenes)
    bul = {"arrived": np.zeros((n, a), bool), "collided": np.zeros((n, a), bool),
           "steps": np.zeros((n, a), np.int32), "dt": cfg.robot.dt,
           "hit": {**empty_hits((n, a)), "gap": np.zeros((n, a)), "depth": np.zeros((n, a)),
                   "via": np.full((n, a), "", dtype=object)}, "control_steps": 0}
    options = dict(bullet_options or {})

    def take(e: int, r: dict) -> None:
        for k in ("arrived", "collided", "steps"):
            bul[k][e] = r[k]
        for k in bul["hit"]:
            bul["hit"][k][e] = r["hit"][k]
        bul["control_steps"] += int(np.asarray(r["steps"]).max())
        if on_episode is not None:
            on_episode(e, r)

    if workers == 1 or n <= 1:
        actor = make_bullet_actor(policy, cfg)
        for e, sc in enumerate(scenes):
            take(e, run_bullet_episode(sc, cfg, actor, bullet_rng(seed, e, noise_offset), robot, **options))
        return bul
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed
    host = dataclasses.replace(policy, params=jax.device_get(policy.params))
    tasks = [(e, jax.device_get(sc), seed, noise_offset) for e, sc in enumerate(scenes)]
    with ProcessPoolExecutor(max_workers=min(workers, n), mp_context=mp.get_context("spawn"),
                             initializer=_init_worker, initargs=(host, cfg, robot, options)) as pool:
        for fut in as_completed([pool.submit(_worker_episode, t) for t in tasks]):
            take(*fut.result())
    return bul


# ------------------------------------------------------------------------------------------
# the surrogate side
# ------------------------------------------------------------------------------------------
def surrogate_results(policy: PolicySpec, protocol: str, episodes: int, seed: int, scenario: str | None,
                      max_steps: int | None, progress: bool, noise_seed: int | None = None) -> dict:
    """Per-trial (E, A) arrays of the surrogate on the same scenes (``evaluate_policy``), with
    ``hit``: what each collision hit (the records' ``hit``, as (E, A) arrays of ``HIT_FIELDS``).
    ``noise_seed``: the surrogate's noise streams of another seed on these scenes."""
    r = evaluate_policy(policy, protocol, episodes, seed, max_steps=max_steps, scenario=scenario,
                        progress=progress, with_records=True, noise_seed=noise_seed)
    a = r["agents"]
    arrived = np.zeros((episodes, a), bool)
    collided = np.zeros((episodes, a), bool)
    steps = np.zeros((episodes, a), np.int32)
    hit = empty_hits((episodes, a))
    for rec in r["records"]:
        e, i = rec["episode"], rec["agent"]
        arrived[e, i] = rec["outcome"] == "success"
        collided[e, i] = rec["outcome"] == "collision"
        steps[e, i] = rec["steps"]
        for k, v in (rec.get("hit") or {}).items():
            if k in hit:
                hit[k][e, i] = v
    return {"arrived": arrived, "collided": collided, "steps": steps, "hit": hit, "dt": r["dt"],
            "via": "lstp_jax.evaluate.evaluate_policy"}


HIT_FIELDS = ("kind", "index", "speed", "closing_speed", "bearing_deg")
"""The per-collision fields both simulators report (PyBullet adds ``gap``, ``depth``, ``via``)."""


def empty_hits(shape: tuple[int, ...]) -> dict:
    """(E, A) arrays of ``HIT_FIELDS`` for trials without a collision."""
    return {"kind": np.full(shape, "none", dtype=object), "index": np.full(shape, -1, np.int64),
            **{k: np.zeros(shape) for k in HIT_FIELDS[2:]}}


# ------------------------------------------------------------------------------------------
# statistics and the table
# ------------------------------------------------------------------------------------------
def summarize(res: dict) -> dict:
    """``metrics.summarize`` of per-trial (E, A) ``arrived`` / ``collided`` / ``steps`` arrays."""
    n = len(np.asarray(res["arrived"]))
    return metrics.summarize(metrics.make_records(range(n), res["arrived"], res["collided"], res["steps"]))


def records_with_hits(res: dict) -> list[dict]:
    """``metrics.make_records`` of one simulator's (E, A) arrays with their ``hit`` (when there)."""
    n = len(np.asarray(res["arrived"]))
    return metrics.make_records(range(n), res["arrived"], res["collided"], res["steps"], hits=res.get("hit"),
                                dt=res.get("dt"))


PAIRED_CLASSES = ("success", "robot", "obstacle", "wall", "trap")
"""Rows / columns of the paired collision-kind table: a collision is named by what it hit."""


def _classes(res: dict) -> np.ndarray:
    out = outcomes_from_flags(res["arrived"], res["collided"]).astype(object)
    kinds = res.get("hit", {}).get("kind")
    if kinds is not None:
        col = out == "collision"
        out[col] = np.where(np.isin(np.asarray(kinds, object)[col], PAIRED_CLASSES), np.asarray(kinds, object)[col],
                            "collision")
    return out.ravel()


def compare(sur: dict, bul: dict) -> dict:
    """Gaps (PyBullet - surrogate), paired agreement, the outcome confusion matrix and, where the
    results carry ``hit``, the collision kinds per simulator and their paired table."""
    ss, sb = summarize(sur), summarize(bul)
    gap = {k: sb[k] - ss[k] for k in ("SR", "CR", "TR", "AS")}
    o_s = outcomes_from_flags(sur["arrived"], sur["collided"]).ravel()
    o_b = outcomes_from_flags(bul["arrived"], bul["collided"]).ravel()
    conf = {a: {b: int(((o_s == a) & (o_b == b)).sum()) for b in OUTCOMES} for a in OUTCOMES}
    both = (o_s == "success") & (o_b == "success")
    st_s = np.asarray(sur["steps"]).ravel()[both]
    st_b = np.asarray(bul["steps"]).ravel()[both]
    out = {"surrogate": ss, "pybullet": sb, "gap": gap, "agreement": float((o_s == o_b).mean()),
           "confusion_surrogate_rows_pybullet_cols": conf,
           "paired_success_steps_gap": float((st_b - st_s).mean()) if both.any() else math.nan}
    if "hit" in sur and "hit" in bul:
        out["collision_kinds"] = {"surrogate": metrics.collision_kinds(records_with_hits(sur)),
                                  "pybullet": metrics.collision_kinds(records_with_hits(bul))}
        c_s, c_b = _classes(sur), _classes(bul)
        out["kinds_surrogate_rows_pybullet_cols"] = {
            a: {b: int(((c_s == a) & (c_b == b)).sum()) for b in PAIRED_CLASSES} for a in PAIRED_CLASSES}
    return out


def kinds_markdown(cmp: dict) -> str:
    """The collision-kinds table (counts and mean relative speed per simulator) and the paired
    table of outcomes with collisions named by what they hit; '' without ``collision_kinds``."""
    ck = cmp.get("collision_kinds")
    if not ck:
        return ""
    ks, kb = ck["surrogate"], ck["pybullet"]
    sp = lambda d, k: fmt_number(d["speed"].get(k))
    lines = ["| collision kind | surrogate | PyBullet | mean relative speed, surrogate / PyBullet (m/s) |",
             "|---|---|---|---|"]
    names = list(metrics.HIT_KIND_NAMES) + (["unknown"] if ks["unknown"] or kb["unknown"] else [])
    for k in names:
        lines.append(f"| robot-{k} | {ks[k]} | {kb[k]} | {sp(ks, k)} / {sp(kb, k)} |")
    lines.append(f"| all | {sum(ks[k] for k in names)} | {sum(kb[k] for k in names)} | |")
    pk = cmp["kinds_surrogate_rows_pybullet_cols"]
    lines += ["", "| surrogate \\ PyBullet | " + " | ".join(PAIRED_CLASSES) + " |",
              "|---" * (len(PAIRED_CLASSES) + 1) + "|"]
    for a in PAIRED_CLASSES:
        lines.append(f"| {a} | " + " | ".join(str(pk[a][b]) for b in PAIRED_CLASSES) + " |")
    return "\n".join(lines)


def markdown(cmp: dict, title: str) -> str:
    ss, sb, g = cmp["surrogate"], cmp["pybullet"], cmp["gap"]
    lines = [f"### {title}", "", "| metric | surrogate | PyBullet | gap (PyBullet − surrogate) |", "|---|---|---|---|"]
    for k in ("SR", "CR", "TR"):
        lines.append(f"| {k} % | {fmt_number(ss[k])} [{ss[k + '_ci'][0]:.1f}, {ss[k + '_ci'][1]:.1f}] | "
                     f"{fmt_number(sb[k])} [{sb[k + '_ci'][0]:.1f}, {sb[k + '_ci'][1]:.1f}] | {g[k]:+.2f} |")
    as_gap = "–" if math.isnan(g["AS"]) else f"{g['AS']:+.2f}"
    lines.append(f"| AS (steps) | {fmt_number(ss['AS'])} | {fmt_number(sb['AS'])} | {as_gap} |")
    lines.append("")
    lines.append(f"{ss['trials']} agent-trials per simulator on the same scenes; paired outcome agreement "
                 f"{100 * cmp['agreement']:.1f} %; intervals: 95 % Wilson.")
    c = cmp["confusion_surrogate_rows_pybullet_cols"]
    lines += ["", "| surrogate \\ PyBullet | success | collision | trap |", "|---|---|---|---|"]
    for a in OUTCOMES:
        lines.append(f"| {a} | " + " | ".join(str(c[a][b]) for b in OUTCOMES) + " |")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------
# the command
# ------------------------------------------------------------------------------------------
def with_calibrated_dynamics(policy: PolicySpec, protocol: str) -> PolicySpec:
    """The same policy whose surrogate runs with ``pybullet_check.calibrate.calibrated_config`` dynamics."""
    from .calibrate import calibrated_config
    base = policy.config if policy.config is not None else preset(get_protocol(protocol).preset)
    return dataclasses.replace(policy, config=calibrated_config(base), label=policy.label + " [calibrated surrogate]")


def evaluate(policy_name: str, protocol: str = _D.protocol, episodes: int | None = _D.episodes, seed: int = _D.seed,
             scenario: str | None = _D.scenario, max_steps: int | None = _D.max_steps, progress: bool = True,
             robot: RobotParams = RobotParams(), policy: PolicySpec | None = None,
             surrogate_dynamics: str = _D.surrogate_dynamics, bullet_options: dict | None = None,
             workers: int = _D.workers) -> dict:
    """Both simulators on the same scenes; returns the comparison dict (see ``compare``).
    ``bullet_options``: keyword arguments of ``run_bullet_episode`` (its one-change switches);
    ``workers``: PyBullet episodes in that many processes (``bullet_results``).
    ``surrogate_dynamics="calibrated"`` runs the surrogate with the PyBullet-calibrated dynamics
    (``calibrated_config``); the PyBullet side is the same either way (the calibration only
    touches the surrogate's actuator / slip fields)."""
    policy = load_policy(policy_name) if policy is None else policy
    if surrogate_dynamics == "calibrated":
        policy = with_calibrated_dynamics(policy, protocol)
    elif surrogate_dynamics != "default":
        raise EvalError(f"surrogate_dynamics {surrogate_dynamics!r} is invalid; allowed: default, calibrated")
    cfg = eval_config(protocol, policy.config, max_steps)
    if scenario is not None:
        from lstp_jax.scenario import ScenarioError, load_scenario
        try:
            _, cfg = load_scenario(scenario, cfg)  # the file's arena and number of agents
        except ScenarioError as e:
            raise EvalError(str(e)) from None
    a = cfg.world.num_agents
    if episodes is None:
        episodes = 1 if scenario is not None else max(1, DEFAULT_TRIALS // a)
    t0 = time.time()
    scenes = episode_scenes(cfg, seed, episodes, scenario)
    sur = surrogate_results(policy, protocol, episodes, seed, scenario, max_steps, progress)
    t_sur = time.time() - t0
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=episodes * a, unit="trial", desc=f"PyBullet {policy.label}", dynamic_ncols=True)
    done: list[dict] = []

    def tick(e: int, r: dict) -> None:
        done.append(r)
        if bar is not None:
            bar.update(a)
            s = summarize({k: np.stack([d[k] for d in done]) for k in ("arrived", "collided", "steps")})
            bar.set_postfix(SR=f"{s['SR']:.1f}", CR=f"{s['CR']:.1f}", refresh=False)

    t1 = time.time()
    try:
        bul = bullet_results(policy, cfg, scenes, seed, robot, bullet_options, workers, on_episode=tick)
    finally:
        if bar is not None:
            bar.close()
    bullet_steps = bul["control_steps"]
    t_bul = time.time() - t1
    cmp = compare(sur, bul)
    cmp.update({
        "policy": policy.label, "policy_type": policy.kind, "path": policy.path, "protocol": protocol,
        "scenario": scenario, "episodes": episodes, "agents": a, "seed": seed,
        "surrogate_dynamics": surrogate_dynamics, "surrogate_dynamics_config": dataclasses.asdict(cfg.dynamics),
        "max_steps": cfg.episode.max_steps, "control_hz": 1.0 / cfg.robot.dt,
        "surrogate_via": sur["via"], "wall_s": {"surrogate": t_sur, "pybullet": t_bul},
        "pybullet_control_steps": bullet_steps, "robot": robot.to_dict(),
        "code_version": code_version(("lstp_jax", "pybullet_check"), per_file=True),
        "bullet_options": dict(bullet_options or {}), "workers": workers,
        "records": [{"episode": e, "agent": i,
                     "surrogate": rs["outcome"], "surrogate_steps": rs["steps"], "surrogate_hit": rs["hit"],
                     "pybullet": rb["outcome"], "pybullet_steps": rb["steps"], "pybullet_hit": rb["hit"]}
                    for rs, rb in zip(records_with_hits(sur), records_with_hits(bul))
                    for e, i in [(rs["episode"], rs["agent"])]],
    })
    return cmp


def main(argv: Sequence[str] | None = None) -> int:
    install = "Needs the pybullet extra: pip install -e '.[pybullet]'" + (
        "" if _PYBULLET_ERROR is None else " (not installed here).")
    args = parse(PybulletEvalConfig, argv, prog="python -m pybullet_check.eval",
                 description=__doc__.split("\n\n")[0] + "\n\n" + install)

    fail = cli_fail
    if _PYBULLET_ERROR is not None:
        return fail(_PYBULLET_ERROR)
    bad = bad_counts(args)
    if bad:
        return fail(bad)
    if args.scenario is not None and not Path(args.scenario).is_file():
        return fail(f"scenario file {args.scenario!r} does not exist")
    if args.json and not Path(args.json).absolute().parent.is_dir():
        return fail(f"output folder of {args.json!r} does not exist")
    if args.json and Path(args.json).is_dir():
        return fail(f"--json {args.json!r} is a folder; give a file name")
    try:
        policy = load_policy(args.checkpoint)
        if args.scenario is not None:  # validate the file before any work
            from lstp_jax.scenario import ScenarioError, load_scenario
            try:
                load_scenario(args.scenario, eval_config(args.protocol, policy.config, args.max_steps))
            except ScenarioError as e:
                raise EvalError(str(e)) from None
        if args.surrogate_dynamics == "calibrated":
            from .calibrate import CALIBRATION_FILE
            if not CALIBRATION_FILE.is_file():
                raise EvalError(f"--surrogate-dynamics calibrated: {CALIBRATION_FILE} does not exist "
                                "(run python -m pybullet_check.calibrate)")
        cmp = evaluate(args.checkpoint, args.protocol, args.episodes, args.seed, args.scenario, args.max_steps,
                       progress=not args.no_progress, policy=policy, surrogate_dynamics=args.surrogate_dynamics,
                       workers=args.workers)
    except EvalError as e:
        return fail(str(e))
    where = f"scenario {Path(args.scenario).name}" if args.scenario else f"{args.protocol} scenes (seed {args.seed})"
    print(markdown(cmp, f"{cmp['policy']}: PyBullet vs surrogate, {where}"))
    print("\nWhat the collisions hit (per simulator; paired: each trial's outcome, a collision named by what it hit):\n")
    print(kinds_markdown(cmp))
    print(f"\nsurrogate via {cmp['surrogate_via']}; wall time surrogate {cmp['wall_s']['surrogate']:.1f} s, "
          f"PyBullet {cmp['wall_s']['pybullet']:.1f} s")
    if args.json:
        cmp["command"] = " ".join(shlex.quote(a) for a in ["python", "-m", "pybullet_check.eval"] +
                                  list(argv if argv is not None else sys.argv[1:]))
        write_json(args.json, cmp)
    return 0


if __name__ == "__main__":
    sys.exit(main())
