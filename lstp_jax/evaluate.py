"""``python -m lstp_jax.evaluate``: SR / CR / TR / AS of policies on the paper's protocols (SPEC §9).

::

    python -m lstp_jax.evaluate POLICY... --protocol table1|table2|table1-orig|table2-orig [--episodes N] [--seed S]
        [--scenario PATH] [--json OUT] [--plot OUT.png] [--stochastic] [--max-steps N]

Each POLICY is a run folder (its newest checkpoint), a checkpoint folder, or ``orca`` (NH-ORCA,
``lstp_jax.orca``). It prints one markdown table in the paper's layout (with the paper's rows
beside it); ``--json`` writes ``{"protocol", "command", "results": [...]}`` with one summary per
policy (``policy``, ``protocol``, ``trials``, ``SR``, ``CR``, ``TR`` in percent, ``AS`` in steps,
``SR_ci`` ... 95 % Wilson intervals in percent, the settings, ``collision_kinds`` (collisions per
kind: robot, obstacle, wall) and ``records``: one ``{"episode", "agent", "outcome", "steps",
"hit"}`` per agent-trial, ``hit`` = what a collision hit (``metrics.make_records``), else null).
A missing or broken checkpoint is reported (exit code 2, naming the path) before any work starts. Python API:
``evaluate_policy(policy_or_path, protocol, episodes, seed, ...) -> dict``.

Protocols, evaluation configs, episode keys and scene sampling are in ``lstp_jax.protocols``
(seeds disjoint from training: ``PRNGKey(10_000 + seed)``; an episode's result depends only on
(seed, episode, policy), not on the batching, and every policy of one command sees the same
scenes); policy resolution and actors in ``lstp_jax.policies``. This module is the evaluation
loop (the slot-refill scheduler) and its command line.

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

How it runs
-----------
A batch of episode slots (``batch_agents // num_agents`` episodes) is advanced by one jitted
``lax.scan`` over ``chunk`` steps; between chunks, the host harvests the episodes whose agents
are all finished and refills their slots with the next episodes (a slot's state is re-set with
``reset_to``), so a long trap does not hold up the others; it stops when all episodes are done.
Deterministic actions (the Gaussian mean) by default; ``--stochastic`` samples.
"""
from __future__ import annotations

import math
import shlex
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Callable, Literal, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import tyro

from . import metrics
from .checkpoint import CheckpointError
from .cli import bad_counts, cli_fail, code_version, parse, use_compilation_cache, write_json
from .config import Config
from .env import HIT_KINDS, NavEnv
from .policies import PolicySpec, make_actor, resolve_policy
from .protocols import EVAL_SEED_BASE, PROTOCOLS, Protocol, episode_keys, eval_config, get_protocol, \
    sample_scenes, table_notes
from .scenario import ScenarioError, load_scenario
from .types import Scene


class _Runner:
    """Jitted reset / chunk functions for one (config, actor) pair."""

    def __init__(self, cfg: Config, actor: Callable, chunk: int):
        env = NavEnv(cfg)
        self.env, self.cfg, self.chunk = env, cfg, chunk

        def reset(ep_keys, scenes):
            keys = jax.vmap(lambda k: jax.random.fold_in(k, 1))(ep_keys)
            return jax.vmap(env.reset_to)(keys, scenes)

        def run_chunk(params, state, obs, ep_keys, arrived, collided, hit=None):
            hit = _no_hits(arrived.shape) if hit is None else hit

            def step(carry, _):
                state, obs, arrived, collided, hit = carry
                ks = jax.vmap(lambda k, t: jax.random.split(jax.random.fold_in(jax.random.fold_in(k, 2), t)))(
                    ep_keys, state.t)
                cmd = actor(params, ks[:, 1], state, obs)
                state, obs, _, _, info = jax.vmap(env.step_command)(ks[:, 0], state, cmd)
                # what the (first) collision hit, latched (an agent freezes at it)
                col = info["collided"]
                new = dict(info, hit_yaw=state.yaw)
                hit = {k: jnp.where(col.reshape(col.shape + (1,) * (v.ndim - col.ndim)), new[k], v)
                       for k, v in hit.items()}
                return ((state, obs, arrived | info["arrived"], collided | info["collided"], hit),
                        (state.pos, state.active))

            carry, (pos, active) = jax.lax.scan(step, (state, obs, arrived, collided, hit), None, length=chunk)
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


HIT_FIELDS = ("hit_kind", "hit_index", "hit_speed", "hit_closing_speed", "hit_direction", "hit_yaw")
"""The ``NavEnv`` step-info fields of a collision that the evaluation keeps per agent-trial, plus
the robot's yaw at it (``hit_yaw``): the bearing is taken from ``hit_direction`` and ``hit_yaw``
on the host (float64 of bit-identical inputs), so the records do not depend on the batching."""


def _no_hits(shape: tuple[int, ...]) -> dict:
    out = {"hit_kind": jnp.zeros(shape, jnp.int32), "hit_index": jnp.full(shape, -1, jnp.int32)}
    out.update({k: jnp.zeros(shape, jnp.float32) for k in ("hit_speed", "hit_closing_speed", "hit_yaw")})
    out["hit_direction"] = jnp.zeros(shape + (2,), jnp.float32)
    return out


def _take(tree, idx):
    idx = jnp.asarray(np.asarray(idx, np.int32))
    return jax.tree.map(lambda x: x[idx], tree)


def run_episodes(runner: _Runner, params: Any, scenes: Scene, keys: jax.Array, episodes: Sequence[int],
                 batch: int, record: Sequence[int] = (), bar=None) -> dict:
    """Run every episode (index i into ``scenes``/``keys``, labelled ``episodes[i]``) to its end.

    Returns arrays (n, A) ``arrived``, ``collided``, ``steps``, ``hit`` (a dict of (n, A) arrays,
    ``HIT_FIELDS``: what each collision hit, see ``lstp_jax.env``) and, for the positions
    ``record`` (indices into episodes), trajectories (T+1, A, 2) from the start pose."""
    n = len(episodes)
    a = scenes.start_pos.shape[1]
    b = max(1, min(batch, n))
    t_max = runner.cfg.episode.max_steps
    arrived_all = np.zeros((n, a), bool)
    collided_all = np.zeros((n, a), bool)
    steps_all = np.zeros((n, a), np.int32)
    hit_all = {k: np.array(v) for k, v in _no_hits((n, a)).items()}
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
    hit = _no_hits((b, a))
    no_hit = hit
    nxt = b
    params = jax.device_put(params) if params is not None else None
    while (slot_ep >= 0).any():
        (state, obs, arrived, collided, hit), pos, _ = runner.run_chunk(params, state, obs, slot_keys, arrived,
                                                                        collided, hit)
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
        hit_np = {k: np.asarray(v) for k, v in hit.items()}
        refill = []
        for s in np.nonzero(done)[0]:
            e = slot_ep[s]
            arrived_all[e], collided_all[e], steps_all[e] = arr_np[s], col_np[s], steps_np[s]
            for k in hit_all:
                hit_all[k][e] = hit_np[k][s]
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
            hit = {k: jnp.where(m.reshape((-1,) + (1,) * (v.ndim - 1)), no_hit[k], v) for k, v in hit.items()}
    return {"arrived": arrived_all, "collided": collided_all, "steps": steps_all, "hit": hit_all,
            "trajectories": trajs}


HIT_DECIMALS = {"speed": 3, "closing_speed": 3, "bearing_deg": 2}
"""Decimals the records keep of a collision's speeds (m/s) and bearing (deg). The simulator's
float32 values of these can differ in the last bits with the batch width (XLA vectorises
arctan2, sin, cos and fused multiply-adds differently); at mm/s and 0.01 deg the records do not
depend on the batching, as the outcomes and steps do not."""


def hits_from_info(hit: dict) -> dict:
    """``run_episodes``' ``hit`` arrays (n, A) as ``metrics.make_records``' ``hits``: kind names
    (``lstp_jax.env.HIT_KINDS``), index, speed, closing speed, bearing in degrees (``HIT_DECIMALS``)."""
    d = np.asarray(hit["hit_direction"], np.float64)
    yaw = np.asarray(hit["hit_yaw"], np.float64)
    bearing = np.degrees(np.angle(np.exp(1j * (np.arctan2(d[..., 1], d[..., 0]) - yaw))))
    out = {"kind": np.asarray(HIT_KINDS, dtype=object)[np.asarray(hit["hit_kind"])],
           "index": np.asarray(hit["hit_index"]), "speed": np.asarray(hit["hit_speed"], np.float64),
           "closing_speed": np.asarray(hit["hit_closing_speed"], np.float64), "bearing_deg": bearing}
    for k, nd in HIT_DECIMALS.items():
        out[k] = np.round(out[k], nd) + 0.0  # + 0.0: no -0.0
    return out


# ------------------------------------------------------------------------------------------
# the API
# ------------------------------------------------------------------------------------------
def _broadcast_scene(scene: Scene, n: int) -> Scene:
    return jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x), (n,) + jnp.shape(x)), scene)


@dataclass(frozen=True)
class EvaluateConfig:
    """``python -m lstp_jax.evaluate POLICY...``: every field is a flag (the defaults of
    ``evaluate_policy`` too)."""

    policies: Annotated[tuple[str, ...], tyro.conf.Positional, tyro.conf.arg(metavar="POLICY")]
    """run folder, checkpoint folder, or 'orca' (one or more)"""
    protocol: Literal[tuple(sorted(PROTOCOLS))] = "table1"  # type: ignore[valid-type]
    """the evaluation protocol (lstp_jax.protocols.PROTOCOLS)"""
    episodes: Optional[int] = None
    """episodes (None: the protocol's 1000 / 100; with --scenario: 1 per file)"""
    seed: int = 0
    """evaluation seed (root key PRNGKey(10000+seed), lstp_jax.protocols.EVAL_SEED_BASE + seed)"""
    scenario: Optional[str] = None
    """a scenario JSON file or a folder of them"""
    json: Optional[str] = None
    """write the summaries and per-trial records here"""
    plot: Optional[str] = None
    """write trajectory panels (paper Fig. 5 style) to this PNG"""
    plot_episodes: int = 2
    """episodes drawn by --plot"""
    stochastic: bool = False
    """sample actions instead of the Gaussian mean"""
    max_steps: Optional[int] = None
    """T_max in steps at 60 Hz (None: 2500; kept in seconds for other control rates)"""
    batch_agents: int = 256
    """agents simulated at once"""
    chunk: int = 100
    """steps per jitted chunk between host checks"""
    no_paper: bool = False
    """do not print the paper's rows beside"""
    no_progress: bool = False
    """no progress bar"""


_D = EvaluateConfig  # the defaults of evaluate_policy are the command line's


def evaluate_policy(policy: Any, protocol: str | Protocol = _D.protocol, episodes: int | None = _D.episodes,
                    seed: int = _D.seed, *, stochastic: bool = _D.stochastic, max_steps: int | None = _D.max_steps,
                    scenario: str | Path | None = _D.scenario, batch_agents: int = _D.batch_agents,
                    chunk: int = _D.chunk, trajectories: int = 0, progress: bool = False,
                    with_records: bool = True, noise_seed: int | None = None) -> dict:
    """Evaluate one policy (``"orca"``, a run / checkpoint path, a ``LoadedPolicy`` or a
    ``PolicySpec``) on a protocol or on one scenario file; returns the summary dict
    (``metrics.summarize`` keys plus the settings and, with ``with_records``, the per-trial
    ``records``). ``trajectories=k`` adds ``"trajectories"``: the first k episodes' scenes,
    paths (T+1, A, 2) and outcomes (numpy; dropped from the JSON). ``noise_seed``: draw the reset
    noise, the slip / LiDAR noise and the sampled actions from the episode keys of this seed
    instead of ``seed``'s, on ``seed``'s scenes (the same trials under other noise)."""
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
        run_keys = keys if noise_seed is None else episode_keys(noise_seed, ep_idx)
        res = run_episodes(runner, spec.params, scenes, run_keys, ep_idx, max(1, batch_agents // a),
                           record=range(min(trajectories, n)), bar=bar)
    finally:
        if bar is not None:
            bar.close()
    wall = time.time() - t0
    dt = cfg.robot.dt
    records = metrics.make_records(ep_idx, res["arrived"], res["collided"], res["steps"],
                                   hits=hits_from_info(res["hit"]), dt=dt)
    summ = metrics.summarize(records)
    out: dict[str, Any] = {
        "policy": spec.label, "policy_type": spec.kind, "path": spec.path,
        "protocol": proto.name if scenario is None else f"scenario:{Path(scenario).name}",
        "scenario": None if scenario is None else str(scenario),
        **summ,
        "AS_s": summ["AS"] * dt if not math.isnan(summ["AS"]) else math.nan,
        "AS_60hz": summ["AS"] * dt * proto.hz if not math.isnan(summ["AS"]) else math.nan,
        "episodes": n, "agents": a, "seed": seed, "eval_key": f"PRNGKey({EVAL_SEED_BASE + seed})",
        "noise_seed": seed if noise_seed is None else noise_seed,
        "deterministic": not stochastic, "control_hz": 1.0 / dt, "dt": dt,
        "max_steps": cfg.episode.max_steps, "max_seconds": cfg.episode.max_steps * dt,
        "noise": {"lidar_std": cfg.lidar.noise_std, "slip_std": cfg.dynamics.slip_std},
        "scene_redraws": int(attempts.sum()) if attempts is not None else 0,
        "collision_kinds": metrics.collision_kinds(records),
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
    args = parse(EvaluateConfig, argv, prog="python -m lstp_jax.evaluate", description=__doc__.split("\n\n")[0])
    if not args.policies:
        return cli_fail("give at least one POLICY (a run folder, a checkpoint folder, or 'orca')")
    proto = PROTOCOLS[args.protocol]
    code = code_version()  # before any work: the sources as this process imported them
    use_compilation_cache()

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
        write_json(args.json, doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
