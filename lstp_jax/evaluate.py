"""``python -m lstp_jax.evaluate``: SR / CR / TR / AS of policies on the paper's protocols (SPEC §9).

::

    python -m lstp_jax.evaluate POLICY... --protocol table1|table2|table1-orig|table2-orig [--episodes N] [--seed S]
        [--scenario PATH] [--json OUT] [--plot OUT.png] [--stochastic] [--max-steps N]

Each POLICY is a run folder (its newest checkpoint), a checkpoint folder, or ``orca`` (NH-ORCA,
``lstp_jax.orca``). It prints one markdown table in the paper's layout (with the paper's rows
beside it); ``--json`` writes ``{"protocol", "command", "results": [...]}`` with one summary per
policy (``policy``, ``protocol``, ``trials``, ``SR``, ``CR``, ``TR`` in percent, ``AS`` in steps,
``SR_ci`` ... 95 % Wilson intervals in percent, the settings, and ``records``: one
``{"episode", "agent", "outcome", "steps"}`` per agent-trial). A missing or broken checkpoint is
reported (exit code 2, naming the path) before any work starts. Python API:
``evaluate_policy(policy_or_path, protocol, episodes, seed, ...) -> dict``.

Protocols
---------
``table1``: the ``single-30`` world (1 agent, 30 obstacles, 8 x 8 m), 1000 episodes.
``table2``: the ``multi-10`` world (10 agents, 35 obstacles, 10 x 10 m), 100 episodes.
T_max = 2500 steps at 60 Hz, i.e. a time limit of 41.67 s.
``table1-orig`` / ``table2-orig``: the original code's test worlds (``test.py`` with
``env_sim/my_env.py`` of ``xrdiao/LSTP-Nav``), which are not the spec's: 30 (35) obstacle centres
uniform in 20 x 20 m, 1 (10) robots evenly spaced on a circle of radius 17 m facing the centre,
each crossing to the antipodal point (``layout="circle"``); the spec's 0.1 m arrival radius (the
code's was 2.3 m) and a 120 s limit (the code's: 500 s), 1000 agent-trials as in the spec.

Which environment a policy is evaluated in
------------------------------------------
A checkpoint is evaluated with ITS OWN training environment settings (``lp.config``: control
rate, LiDAR, noise, dynamics, reward, robot) and the protocol preset's ``world`` (arena,
obstacles, agents, placement), in evaluation mode (no replay; an agent that arrives or collides
freezes as a static disk). The time limit is kept in seconds: a checkpoint trained at another
control rate runs at its own rate with T_max = round(41.67 s / dt) steps, and its AS is in its
own steps (the JSON also has ``AS_s`` in seconds and ``AS_60hz`` in 60 Hz steps; the table
says so in a note). ``orca`` runs in the protocol preset's own config (60 Hz, with noise) and
sees exact positions, velocities (from the state's yaw and measured speed), goals and obstacle
geometry. The replay ring buffer is cut to one slot in evaluation (it is unused there; this only
saves memory).

Seeds (disjoint from training)
------------------------------
Training uses ``PRNGKey(seed)`` with small seeds. Evaluation derives everything from
``base = PRNGKey(10_000 + seed)`` (``EVAL_SEED_BASE``): episode e uses ``k = fold_in(base, e)``;
its scene is drawn from ``fold_in(fold_in(k, 0), attempt)`` (attempt 0, 1, ... until the
placement constraints are met), its reset noise from ``fold_in(k, 1)`` and the step at time t from
``fold_in(fold_in(k, 2), t)`` (split into the simulator's key and the action-sampling key).
So an episode's result depends only on (seed, episode, policy), not on the batching, and every
policy of one command sees the same scenes.

How it runs
-----------
A batch of episode slots (``batch_agents // num_agents`` episodes) is advanced by one jitted
``lax.scan`` over ``chunk`` steps; between chunks, the host harvests the episodes whose agents
are all finished and refills their slots with the next episodes (a slot's state is re-set with
``reset_to``), so a long trap does not hold up the others; it stops when all episodes are done.
Deterministic actions (the Gaussian mean) by default; ``--stochastic`` samples.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import shlex
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from . import metrics
from .checkpoint import CheckpointError, LoadedPolicy
from .config import Config, preset
from .dynamics import command_from_action
from .env import NavEnv
from .orca import OrcaConfig, orca_command
from .ppo import flat_inputs
from .scenario import ScenarioError, load_scenario, sample_scene
from .types import Scene

EVAL_SEED_BASE = 10_000
"""Evaluation root key = PRNGKey(EVAL_SEED_BASE + seed) (training uses PRNGKey(seed))."""

MAX_SCENE_ATTEMPTS = 32


@dataclass(frozen=True)
class Protocol:
    name: str
    preset: str
    episodes: int
    title: str
    max_steps: int = 2500  # T_max in steps at the reference rate
    hz: float = 60.0  # reference control rate of T_max and of the paper's AS
    note: str = ""  # printed under the protocol's tables

    @property
    def max_seconds(self) -> float:
        return self.max_steps / self.hz


_ORIG_NOTE = ("* (orig code) rows: the original code's own result files for this world "
              "(artifacts/data/*.json of xrdiao/LSTP-Nav), arrival radius 2.3 m (here 0.1 m), limit 500 s, "
              "AS in its 40 Hz steps; (paper) rows: the paper's tables, which the paper says were "
              "measured in 8×8 m / 10×10 m (the `table1` / `table2` protocols).")

PROTOCOLS: dict[str, Protocol] = {
    "table1": Protocol("table1", "single-30", 1000, "Table I: 1 agent, 30 obstacles, 8×8 m"),
    "table2": Protocol("table2", "multi-10", 100, "Table II: 10 agents, 35 obstacles, 10×10 m"),
    # the original code's test set-ups (obstacles in 20 x 20 m, robots crossing a circle of
    # radius 17 m; its limit was 20000 steps at 40 Hz = 500 s, here 120 s)
    "table1-orig": Protocol("table1-orig", "orig-single-30", 1000,
                            "Table I, original code's world: 1 agent crossing 30 obstacles in 20×20 m (circle r = 17 m)",
                            max_steps=7200, note=_ORIG_NOTE),
    "table2-orig": Protocol("table2-orig", "orig-multi-10", 100,
                            "Table II, original code's world: 10 agents swapping across a circle (r = 17 m), "
                            "35 obstacles in 20×20 m", max_steps=7200, note=_ORIG_NOTE),
}


def get_protocol(protocol: str | Protocol) -> Protocol:
    if isinstance(protocol, Protocol):
        return protocol
    if protocol not in PROTOCOLS:
        raise ValueError(f"unknown protocol {protocol!r}; known: {', '.join(PROTOCOLS)}")
    return PROTOCOLS[protocol]


def eval_config(protocol: str | Protocol, base: Config | None = None, max_steps: int | None = None) -> Config:
    """The evaluation config: ``base``'s settings (default: the protocol preset's) with the
    protocol preset's world, T_max in ``base``'s control steps, evaluation mode.

    ``max_steps`` overrides T_max, counted in steps at the protocol's reference rate (60 Hz);
    the time limit in seconds is what is kept across control rates.
    """
    proto = get_protocol(protocol)
    ref = preset(proto.preset)
    base = ref if base is None else base
    seconds = (proto.max_steps if max_steps is None else int(max_steps)) / proto.hz
    steps = max(1, int(round(seconds / base.robot.dt)))
    cfg = dataclasses.replace(
        base, name=ref.name, world=ref.world,
        episode=dataclasses.replace(base.episode, max_steps=steps),
        replay=dataclasses.replace(base.replay, buffer_len=1))
    return cfg.eval_mode().validate()


# ------------------------------------------------------------------------------------------
# policies
# ------------------------------------------------------------------------------------------
@dataclass
class PolicySpec:
    """What ``evaluate_policy`` needs of a policy: a label, its kind, params, training config."""

    label: str
    kind: str  # "orca" or a network type (lstp, gru, linear, cnn)
    config: Config | None = None  # training environment config (None: the protocol preset's)
    params: Any = None
    net: Any = None
    path: str | None = None
    orca: OrcaConfig | None = None


def _run_name(path: Path) -> str:
    p = Path(path)
    if p.parent.name == "checkpoints":
        return f"{p.parent.parent.name}/{p.name}"
    return p.name


def resolve_policy(policy: Any) -> PolicySpec:
    """``"orca"``, a path (run or checkpoint folder), a ``LoadedPolicy`` or a ``PolicySpec``.

    Raises ``CheckpointError`` (naming the path) for a checkpoint that is missing or broken."""
    if isinstance(policy, PolicySpec):
        return policy
    if isinstance(policy, OrcaConfig):
        return PolicySpec(label="NH-ORCA", kind="orca", orca=policy)
    if isinstance(policy, str) and policy.lower() in ("orca", "nh-orca"):
        return PolicySpec(label="NH-ORCA", kind="orca")
    if isinstance(policy, LoadedPolicy):
        lp = policy
    else:
        from .checkpoint import load
        lp = load(policy)
    label = f"{metrics.POLICY_LABELS.get(lp.policy, lp.policy)} ({_run_name(lp.path)})"
    try:
        net = lp.network()
    except Exception as e:  # unknown policy type or kwargs
        raise CheckpointError(f"checkpoint {str(lp.path)!r}: cannot build its network ({e})") from None
    return PolicySpec(label=label, kind=lp.policy, config=lp.config, params=lp.params, net=net,
                      path=str(lp.path))


def make_actor(spec: PolicySpec, cfg: Config, stochastic: bool = False) -> Callable:
    """``act(params, keys (E,), state, obs) -> cmd (E, A, 2)`` physical (v, w) commands."""
    rb = cfg.robot
    if spec.kind == "orca":
        ocfg = (spec.orca or OrcaConfig(time_step=rb.dt)).validate()

        def act(params, keys, state, obs):
            vxy = state.vel[..., :1] * jnp.stack([jnp.cos(state.yaw), jnp.sin(state.yaw)], -1)

            def one(s, v):
                return orca_command(s.pos, s.yaw, v, s.goal, s.active, s.scene.obstacles, rb.radius,
                                    rb.v_max, rb.w_max, ocfg)

            return jax.vmap(one)(state, vxy)

        return act

    net = spec.net

    def act(params, keys, state, obs):
        e, a = state.pos.shape[:2]
        scans, st = flat_inputs(obs)
        mean, log_std, _ = net.apply(params, scans, st)
        mean = mean.reshape(e, a, 2)
        if stochastic:
            noise = jax.vmap(lambda k: jax.random.normal(k, (a, 2)))(keys)
            mean = mean + jnp.exp(log_std) * noise
        return command_from_action(mean, rb.v_max, rb.w_max)

    return act


# ------------------------------------------------------------------------------------------
# the batched runner
# ------------------------------------------------------------------------------------------
def episode_keys(seed: int, episodes: Sequence[int]) -> jax.Array:
    """Raw PRNG keys of the evaluation episodes (see the module docstring)."""
    base = jax.random.PRNGKey(EVAL_SEED_BASE + int(seed))
    return jax.vmap(lambda e: jax.random.fold_in(base, e))(jnp.asarray(np.asarray(episodes, np.int32)))


_SCENE_FNS: dict = {}


def sample_scenes(cfg: Config, keys: jax.Array, batch: int = 256) -> tuple[Scene, np.ndarray]:
    """One valid scene per episode key (re-drawn with the next attempt key until ``ok``);
    returns the stacked scenes and the attempts used per episode."""
    if cfg not in _SCENE_FNS:
        _SCENE_FNS[cfg] = jax.jit(jax.vmap(lambda k, att: sample_scene(
            jax.random.fold_in(jax.random.fold_in(k, 0), att), cfg)))
    fn = _SCENE_FNS[cfg]
    n = keys.shape[0]
    parts = []
    attempts_all = []
    for lo in range(0, n, batch):
        k = keys[lo:lo + batch]
        m = k.shape[0]
        if m < batch and n > batch:  # keep one compiled shape
            k = jnp.concatenate([k, jnp.broadcast_to(k[:1], (batch - m,) + k.shape[1:])], 0)
        att = np.zeros(k.shape[0], np.int32)
        scenes = fn(k, jnp.asarray(att))
        ok = np.asarray(scenes.ok)
        while not ok[:m].all():
            if att.max() >= MAX_SCENE_ATTEMPTS:
                raise ScenarioError(f"could not place the agents of {int((~ok[:m]).sum())} evaluation "
                                    f"scene(s) in {MAX_SCENE_ATTEMPTS} attempts ({cfg.name} world)")
            att = np.where(ok, att, att + 1).astype(np.int32)
            again = fn(k, jnp.asarray(att))
            sel = jnp.asarray(~ok)
            scenes = jax.tree.map(lambda new, old: jnp.where(sel.reshape((-1,) + (1,) * (old.ndim - 1)), new, old),
                                  again, scenes)
            ok = np.asarray(scenes.ok)
        parts.append(jax.tree.map(lambda x: x[:m], scenes))
        attempts_all.append(att[:m])
    scenes = jax.tree.map(lambda *xs: jnp.concatenate(xs, 0), *parts) if len(parts) > 1 else parts[0]
    return scenes, np.concatenate(attempts_all)


class _Runner:
    """Jitted reset / chunk functions for one (config, actor) pair."""

    def __init__(self, cfg: Config, actor: Callable, chunk: int):
        env = NavEnv(cfg)
        self.env, self.cfg, self.chunk = env, cfg, chunk

        def reset(ep_keys, scenes):
            keys = jax.vmap(lambda k: jax.random.fold_in(k, 1))(ep_keys)
            return jax.vmap(env.reset_to)(keys, scenes)

        def run_chunk(params, state, obs, ep_keys, arrived, collided):
            def step(carry, _):
                state, obs, arrived, collided = carry
                ks = jax.vmap(lambda k, t: jax.random.split(jax.random.fold_in(jax.random.fold_in(k, 2), t)))(
                    ep_keys, state.t)
                cmd = actor(params, ks[:, 1], state, obs)
                state, obs, _, _, info = jax.vmap(env.step_command)(ks[:, 0], state, cmd)
                return (state, obs, arrived | info["arrived"], collided | info["collided"]), (state.pos, state.active)

            carry, (pos, active) = jax.lax.scan(step, (state, obs, arrived, collided), None, length=chunk)
            return carry, pos, active

        self.reset = jax.jit(reset)
        self.run_chunk = jax.jit(run_chunk)


_RUNNERS: dict = {}


def _runner(spec: PolicySpec, cfg: Config, stochastic: bool, chunk: int) -> _Runner:
    try:
        net_key = hash(spec.net) and spec.net
    except TypeError:
        net_key = id(spec.net)
    key = (spec.kind, net_key, spec.orca, cfg, stochastic, chunk)
    if key not in _RUNNERS:
        _RUNNERS[key] = _Runner(cfg, make_actor(spec, cfg, stochastic), chunk)
    return _RUNNERS[key]


def _take(tree, idx):
    idx = jnp.asarray(np.asarray(idx, np.int32))
    return jax.tree.map(lambda x: x[idx], tree)


def run_episodes(runner: _Runner, params: Any, scenes: Scene, keys: jax.Array, episodes: Sequence[int],
                 batch: int, record: Sequence[int] = (), bar=None) -> dict:
    """Run every episode (index i into ``scenes``/``keys``, labelled ``episodes[i]``) to its end.

    Returns arrays (n, A) ``arrived``, ``collided``, ``steps`` and, for the positions ``record``
    (indices into episodes), trajectories (T+1, A, 2) from the start pose."""
    n = len(episodes)
    a = scenes.start_pos.shape[1]
    b = max(1, min(batch, n))
    t_max = runner.cfg.episode.max_steps
    arrived_all = np.zeros((n, a), bool)
    collided_all = np.zeros((n, a), bool)
    steps_all = np.zeros((n, a), np.int32)
    record = set(int(r) for r in record)
    trajs: dict[int, list] = {}

    slot_ep = np.arange(b)  # index into episodes, -1 = idle
    state, obs = runner.reset(keys[:b], _take(scenes, np.arange(b)))
    slot_keys = keys[:b]
    for i in range(b):
        if i in record:
            trajs[i] = [np.asarray(scenes.start_pos[i])[None]]
    arrived = jnp.zeros((b, a), bool)
    collided = jnp.zeros((b, a), bool)
    nxt = b
    params = jax.device_put(params) if params is not None else None
    while (slot_ep >= 0).any():
        (state, obs, arrived, collided), pos, _ = runner.run_chunk(params, state, obs, slot_keys, arrived, collided)
        act = np.asarray(state.active)
        t = np.asarray(state.t)
        done = (slot_ep >= 0) & (~act.any(1) | (t >= t_max))
        if trajs:
            pos_np = None
            for s in np.nonzero(slot_ep >= 0)[0]:
                if slot_ep[s] in trajs:
                    pos_np = np.asarray(pos) if pos_np is None else pos_np
                    trajs[slot_ep[s]].append(pos_np[:, s])
        if not done.any():
            continue
        arr_np, col_np, steps_np = np.asarray(arrived), np.asarray(collided), np.asarray(state.ep_steps)
        refill = []
        for s in np.nonzero(done)[0]:
            e = slot_ep[s]
            arrived_all[e], collided_all[e], steps_all[e] = arr_np[s], col_np[s], steps_np[s]
            if e in trajs:
                tr = np.concatenate(trajs[e], 0)
                trajs[e] = tr[: int(steps_np[s].max()) + 1]
            if bar is not None:
                bar.update(a)
            if nxt < n:
                slot_ep[s] = nxt
                refill.append(s)
                if nxt in record:
                    trajs[nxt] = [np.asarray(scenes.start_pos[nxt])[None]]
                nxt += 1
            else:
                slot_ep[s] = -1
        if refill:
            src = np.where(np.isin(np.arange(b), refill), np.maximum(slot_ep, 0), 0)
            new_keys = keys[jnp.asarray(src)]
            new_state, new_obs = runner.reset(new_keys, _take(scenes, src))
            m = jnp.asarray(np.isin(np.arange(b), refill))
            sel = lambda new, old: jnp.where(m.reshape((-1,) + (1,) * (old.ndim - 1)), new, old)
            state = jax.tree.map(sel, new_state, state)
            obs = jax.tree.map(sel, new_obs, obs)
            slot_keys = jnp.where(m[:, None], new_keys, slot_keys)
            arrived = jnp.where(m[:, None], False, arrived)
            collided = jnp.where(m[:, None], False, collided)
    return {"arrived": arrived_all, "collided": collided_all, "steps": steps_all, "trajectories": trajs}


# ------------------------------------------------------------------------------------------
# the API
# ------------------------------------------------------------------------------------------
def _broadcast_scene(scene: Scene, n: int) -> Scene:
    return jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x), (n,) + jnp.shape(x)), scene)


def evaluate_policy(policy: Any, protocol: str | Protocol = "table1", episodes: int | None = None,
                    seed: int = 0, *, stochastic: bool = False, max_steps: int | None = None,
                    scenario: str | Path | None = None, batch_agents: int = 256, chunk: int = 100,
                    trajectories: int = 0, progress: bool = False, with_records: bool = True) -> dict:
    """Evaluate one policy (``"orca"``, a run / checkpoint path, a ``LoadedPolicy`` or a
    ``PolicySpec``) on a protocol or on one scenario file; returns the summary dict
    (``metrics.summarize`` keys plus the settings and, with ``with_records``, the per-trial
    ``records``). ``trajectories=k`` adds ``"trajectories"``: the first k episodes' scenes,
    paths (T+1, A, 2) and outcomes (numpy; dropped from the JSON)."""
    proto = get_protocol(protocol)
    spec = resolve_policy(policy)
    cfg = eval_config(proto, spec.config, max_steps)
    if episodes is None:
        n = 1 if scenario is not None else proto.episodes
    else:
        n = int(episodes)
    if n < 1:
        raise ValueError(f"episodes = {n} is invalid; allowed: >= 1")
    ep_idx = list(range(n))
    keys = episode_keys(seed, ep_idx)
    t0 = time.time()
    attempts = None
    if scenario is not None:
        env = NavEnv.from_scenario(scenario, cfg)
        cfg = env.config
        scenes = _broadcast_scene(env.fixed_scene, n)
    else:
        scenes, attempts = sample_scenes(cfg, keys)
    a = cfg.world.num_agents
    runner = _runner(spec, cfg, stochastic, min(chunk, cfg.episode.max_steps))
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=n * a, unit="trial", desc=spec.label, dynamic_ncols=True, leave=False)
    try:
        res = run_episodes(runner, spec.params, scenes, keys, ep_idx, max(1, batch_agents // a),
                           record=range(min(trajectories, n)), bar=bar)
    finally:
        if bar is not None:
            bar.close()
    wall = time.time() - t0
    records = metrics.make_records(ep_idx, res["arrived"], res["collided"], res["steps"])
    summ = metrics.summarize(records)
    dt = cfg.robot.dt
    out: dict[str, Any] = {
        "policy": spec.label, "policy_type": spec.kind, "path": spec.path,
        "protocol": proto.name if scenario is None else f"scenario:{Path(scenario).name}",
        "scenario": None if scenario is None else str(scenario),
        **summ,
        "AS_s": summ["AS"] * dt if not math.isnan(summ["AS"]) else math.nan,
        "AS_60hz": summ["AS"] * dt * proto.hz if not math.isnan(summ["AS"]) else math.nan,
        "episodes": n, "agents": a, "seed": seed, "eval_key": f"PRNGKey({EVAL_SEED_BASE + seed})",
        "deterministic": not stochastic, "control_hz": 1.0 / dt, "dt": dt,
        "max_steps": cfg.episode.max_steps, "max_seconds": cfg.episode.max_steps * dt,
        "noise": {"lidar_std": cfg.lidar.noise_std, "slip_std": cfg.dynamics.slip_std},
        "scene_redraws": int(attempts.sum()) if attempts is not None else 0,
        "wall_s": wall, "agent_steps": int(res["steps"].sum()),
        "env_config": cfg.to_dict(),
    }
    if with_records:
        out["records"] = records
    if trajectories:
        outs = metrics.outcomes_from_flags(res["arrived"], res["collided"])
        out["trajectories"] = [
            {"episode": e, "scene": jax.tree.map(lambda x: np.asarray(x[e]), scenes), "path": res["trajectories"][e],
             "outcomes": list(outs[e]), "steps": res["steps"][e].tolist()}
            for e in sorted(res["trajectories"])]
        out["_config"] = cfg
    return out


def table_notes(results: Sequence[dict], proto: Protocol) -> list[str]:
    notes = []
    for r in results:
        hz = r["control_hz"]
        if abs(hz - proto.hz) > 1e-6:
            notes.append(f"* {r['policy']}: evaluated at its training control rate {hz:.4g} Hz "
                         f"(T_max = {r['max_steps']} steps = {r['max_seconds']:.2f} s); its AS is in "
                         f"{hz:.4g} Hz steps ({r['AS_s']:.2f} s = {r['AS_60hz']:.1f} steps at {proto.hz:.0f} Hz).")
    if results:
        r0 = results[0]
        nets = any(r["policy_type"] != "orca" for r in results)
        det = ""
        if nets:
            det = (" learned policies act deterministically (Gaussian mean);" if r0["deterministic"]
                   else " learned policies sample their actions (--stochastic);")
        notes.append(f"* {r0['protocol']}: {r0['episodes']} episodes x {r0['agents']} agent(s), "
                     f"T_max = {r0['max_seconds']:.2f} s ({r0['max_steps']} steps at {r0['control_hz']:.4g} Hz),"
                     f"{det} seed {r0['seed']} (eval key {r0['eval_key']}); SR/CR/TR in % with 95 % Wilson "
                     f"intervals, AS = mean steps of the successes.")
    if proto.note:
        notes.append(proto.note)
    return notes


def _scenario_files(path: str | Path) -> list[Path]:
    p = Path(path)
    if p.is_dir():
        files = sorted(p.glob("*.json"))
        if not files:
            raise ScenarioError(f"scenario folder {str(p)!r} holds no *.json files")
        return files
    if not p.is_file():
        raise ScenarioError(f"scenario path {str(p)!r} does not exist")
    return [p]


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m lstp_jax.evaluate", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("policies", nargs="+", metavar="POLICY", help="run folder, checkpoint folder, or 'orca'")
    ap.add_argument("--protocol", choices=sorted(PROTOCOLS), default="table1")
    ap.add_argument("--episodes", type=int, default=None,
                    help="episodes (default: the protocol's 1000 / 100; with --scenario: 1 per file)")
    ap.add_argument("--seed", type=int, default=0, help=f"evaluation seed (root key PRNGKey({EVAL_SEED_BASE}+seed))")
    ap.add_argument("--scenario", default=None, help="a scenario JSON file or a folder of them")
    ap.add_argument("--json", default=None, help="write the summaries and per-trial records here")
    ap.add_argument("--plot", default=None, help="write trajectory panels (paper Fig. 5 style) to this PNG")
    ap.add_argument("--plot-episodes", type=int, default=2, help="episodes drawn by --plot")
    ap.add_argument("--stochastic", action="store_true", help="sample actions instead of the Gaussian mean")
    ap.add_argument("--max-steps", type=int, default=None,
                    help="T_max in steps at 60 Hz (default 2500; kept in seconds for other control rates)")
    ap.add_argument("--batch-agents", type=int, default=256, help="agents simulated at once")
    ap.add_argument("--chunk", type=int, default=100, help="steps per jitted chunk between host checks")
    ap.add_argument("--no-paper", action="store_true", help="do not print the paper's rows beside")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    proto = PROTOCOLS[args.protocol]
    code = code_version()  # before any work: the sources as this process imported them
    if not os.environ.get("JAX_COMPILATION_CACHE_DIR"):  # reuse compilations across commands
        jax.config.update("jax_compilation_cache_dir", str(Path.home() / ".cache" / "lstp_jax_jit"))

    fail = cli_fail
    bad = bad_counts(args)
    if bad:
        return fail(bad)
    # everything that can fail is checked before any work starts
    specs = []
    for p in args.policies:
        if p.lower() not in ("orca", "nh-orca") and not Path(p).exists():
            return fail(f"checkpoint {p!r} does not exist")
        try:
            specs.append(resolve_policy(p))
        except CheckpointError as e:
            return fail(f"cannot load checkpoint {p!r}: {e}")
    try:
        files = _scenario_files(args.scenario) if args.scenario else [None]
        for f in files:
            if f is not None:
                for s in specs:  # validates the file against every policy's config
                    load_scenario(f, eval_config(proto, s.config, args.max_steps))
    except ScenarioError as e:
        return fail(str(e))
    for out in (args.json, args.plot):
        if out and not Path(out).absolute().parent.is_dir():
            return fail(f"output folder of {out!r} does not exist")
        if out and Path(out).is_dir():
            return fail(f"{out!r} is a folder; give a file name")

    all_results, tables = [], []
    want_traj = args.plot_episodes if args.plot else 0
    for f in files:
        results = []
        for s in specs:
            results.append(evaluate_policy(s, proto, args.episodes, args.seed, stochastic=args.stochastic,
                                           max_steps=args.max_steps, scenario=f, batch_agents=args.batch_agents,
                                           chunk=args.chunk, trajectories=want_traj,
                                           progress=not args.no_progress))
        title = proto.title if f is None else f"Scenario {f.name}"
        refs = [] if (args.no_paper or f is not None) else metrics.REFERENCES[proto.name]
        tables.append(metrics.markdown_table(results, title=title, references=refs, notes=table_notes(results, proto)))
        all_results.append((f, results))
    print("\n\n".join(tables))

    if args.plot:
        from . import viz
        panels = []
        for f, results in all_results:
            panels.extend(results)
        viz.plot_trajectories(panels, args.plot, title=proto.title if args.scenario is None else None)
        print(f"\nwrote {args.plot}", file=sys.stderr)
    if args.json:
        cmd = " ".join(shlex.quote(a) for a in ["python", "-m", "lstp_jax.evaluate"] +
                       list(argv if argv is not None else sys.argv[1:]))
        flat = [{k: v for k, v in r.items() if k not in ("trajectories", "_config")}
                for _, results in all_results for r in results]
        doc = {"protocol": proto.name, "scenario": args.scenario, "command": cmd, "code": code,
               "results": flat}
        Path(args.json).write_text(json.dumps(metrics.strict_json(doc), indent=1, default=_json_default, allow_nan=False))
        print(f"wrote {args.json}", file=sys.stderr)
    return 0


def code_version() -> dict:
    """The git commit of the package, its uncommitted files, and hashes of the source files
    that decide the numbers (as they were imported by this process)."""
    import hashlib
    import subprocess
    from . import env as env_mod, geometry, orca
    root = Path(__file__).resolve().parents[1]
    out: dict[str, Any] = {}
    try:
        out["commit"] = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                                       timeout=10).stdout.strip() or None
        st = subprocess.run(["git", "status", "--porcelain", "--", "lstp_jax"], cwd=root, capture_output=True,
                            text=True, timeout=10).stdout
        out["dirty"] = sorted(line[3:] for line in st.splitlines() if line.strip())
    except (OSError, subprocess.SubprocessError):
        out["commit"], out["dirty"] = None, None
    for m in (orca, env_mod, geometry):
        try:
            out[f"{m.__name__.split('.')[-1]}_sha256"] = hashlib.sha256(Path(m.__file__).read_bytes()).hexdigest()[:16]
        except OSError:
            pass
    return out


def cli_fail(msg: str) -> int:
    """Print ``error: msg`` to stderr; the exit status of a refused command line (2)."""
    print(f"error: {msg}", file=sys.stderr)
    return 2


def bad_counts(args) -> str | None:
    """The error for a non-positive ``--episodes`` / ``--max-steps`` (shared with
    ``pybullet_check.eval``), or None."""
    if args.episodes is not None and args.episodes < 1:
        return f"--episodes {args.episodes} is invalid; allowed: >= 1"
    if args.max_steps is not None and args.max_steps < 1:
        return f"--max-steps {args.max_steps} is invalid; allowed: >= 1"
    return None


def _json_default(o):
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    return str(o)


if __name__ == "__main__":
    sys.exit(main())
