"""Are a policy's traps fixed points that a perturbation breaks? The same trials run with the
deterministic policy until ``--after`` seconds into each trial, and perturbed from then on.

    python scripts/trap_escape_probe.py RUN [RUN ...] --mode noise|bearing [--after 10 20] [--protocol table1]
        [--episodes 300] [--seed 5] [--bearing-deg 90] [--hold-s 2] [--json OUT]

Modes (a probe of the trained policy, no training; ``lstp_jax.evaluate``'s trials and noise):

- ``noise``: the actions are sampled from the policy's own Gaussian (its learned std) once the
  trial is ``--after`` s old, white noise step by step;
- ``bearing``: once the trial is ``--after`` s old, the goal bearing the policy sees is rotated for
  ``--hold-s`` s by the next of (+B, -B, +B/2, -B/2) degrees (B = ``--bearing-deg``), then left true
  for ``--hold-s`` s, and so on: a sub-goal held long enough to leave a pocket.

Each row also runs the unperturbed policy (``--after`` never reached) on the same trials. Prints
one markdown table (SR / CR / TR % per policy and setting).
"""
from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal, Optional

import tyro

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lstp_jax.cli import parse  # noqa: E402


@dataclass(frozen=True)
class ProbeConfig:
    """``python scripts/trap_escape_probe.py RUN [...] --mode noise|bearing``."""

    runs: Annotated[tuple[str, ...], tyro.conf.Positional]
    """policies: run folders or checkpoint folders (LSTP-Net, GRU, Linear or CNN)"""
    mode: Literal["noise", "bearing"] = "noise"
    """the perturbation (module docstring)"""
    after: tuple[float, ...] = (10.0, 20.0)
    """s into the trial at which the perturbation starts, one setting each"""
    bearing_deg: float = 90.0
    """--mode bearing: the largest rotation of the goal bearing, degrees"""
    hold_s: float = 2.0
    """--mode bearing: s each rotation is held, and s of the true bearing after it"""
    protocol: str = "table1"
    """the evaluation protocol (lstp_jax.protocols)"""
    episodes: int = 300
    """episodes, from episode 0 of the seed"""
    seed: int = 5
    """evaluation seed (5: neither the tables' 0 nor the screening's 3)"""
    json: Optional[str] = None
    """also write the rows as JSON here"""


def make_probe_actor(net, cfg, mode: str, after_s: float, bearing_deg: float, hold_s: float):
    """``act(params, keys, state, obs)`` as ``lstp_jax.policies.make_actor``'s, perturbed from
    ``after_s`` seconds into the trial (``state.t``)."""
    import jax
    import jax.numpy as jnp

    from lstp_jax.dynamics import command_from_action
    from lstp_jax.ppo import flat_inputs
    rb = cfg.robot
    offsets = jnp.deg2rad(jnp.array([bearing_deg, -bearing_deg, bearing_deg / 2, -bearing_deg / 2], jnp.float32))

    def act(params, keys, state, obs):
        e, a = state.pos.shape[:2]
        t_s = state.t.astype(jnp.float32) * rb.dt  # (E,)
        late = t_s >= after_s
        if mode == "bearing":
            since = jnp.maximum(t_s - after_s, 0.0)
            block = jnp.floor(since / (2 * hold_s)).astype(jnp.int32)
            on = late & (jnp.mod(since, 2 * hold_s) < hold_s)
            off = jnp.where(on, offsets[block % 4], 0.0)[:, None]
            ang = obs.goal[..., 1] + off
            obs = obs.replace(goal=obs.goal.at[..., 1].set(jnp.arctan2(jnp.sin(ang), jnp.cos(ang))))
        scans, st = flat_inputs(obs, net.stall_input)
        mean, log_std, _ = net.apply(params, scans, st)
        mean = mean.reshape(e, a, 2)
        if mode == "noise":
            noise = jax.vmap(lambda k: jax.random.normal(k, (a, 2)))(keys)
            mean = jnp.where(late[:, None, None], mean + jnp.exp(log_std) * noise, mean)
        return command_from_action(mean, rb.v_max, rb.w_max)

    return act


def main(argv: list[str] | None = None) -> int:
    a = parse(ProbeConfig, argv, prog="python scripts/trap_escape_probe.py", description=__doc__)
    from lstp_jax import evaluate as ev
    from lstp_jax import metrics
    from lstp_jax.policies import resolve_policy
    from lstp_jax.protocols import episode_keys, eval_config, get_protocol, sample_scenes
    if a.episodes < 1 or a.hold_s <= 0 or any(not math.isfinite(t) or t < 0 for t in a.after):
        raise SystemExit("error: --episodes >= 1, --hold-s > 0 and every --after a finite number >= 0")
    rows = []
    print(f"Perturbation `{a.mode}` on `{a.protocol}` (seed {a.seed}, {a.episodes} episodes)"
          + (f", bearing +-{a.bearing_deg:g} deg held {a.hold_s:g} s" if a.mode == "bearing" else "") + "\n")
    print("| policy | from s | SR % | CR % | TR % |")
    print("|---|---|---|---|---|")
    for run in a.runs:
        if not Path(run).exists():
            raise SystemExit(f"error: {run!r} does not exist (a run folder or a checkpoint folder)")
        spec = resolve_policy(run)
        if spec.kind == "orca":
            raise SystemExit("error: the probe perturbs a learned policy; NH-ORCA has none")
        cfg = eval_config(get_protocol(a.protocol), spec.config, None)
        ep = list(range(a.episodes))
        keys = episode_keys(a.seed, ep)
        scenes, _ = sample_scenes(cfg, keys)
        for after in (math.inf,) + tuple(a.after):
            runner = ev._Runner(cfg, make_probe_actor(spec.net, cfg, a.mode, after, a.bearing_deg, a.hold_s),
                                min(64, cfg.episode.max_steps))
            res = ev.run_episodes(runner, spec.params, scenes, keys, ep, max(1, 256 // cfg.world.num_agents))
            s = metrics.summarize(metrics.make_records(ep, res["arrived"], res["collided"], res["steps"], dt=cfg.robot.dt))
            label = "never" if math.isinf(after) else f"{after:g}"
            print(f"| `{run}` | {label} | {s['SR']:.1f} | {s['CR']:.1f} | {s['TR']:.1f} |", flush=True)
            rows.append({"run": run, "after_s": None if math.isinf(after) else after,
                         "SR": s["SR"], "CR": s["CR"], "TR": s["TR"], "trials": s["trials"]})
    if a.json:
        Path(a.json).write_text(json.dumps({"mode": a.mode, "protocol": a.protocol, "seed": a.seed,
                                            "episodes": a.episodes, "bearing_deg": a.bearing_deg,
                                            "hold_s": a.hold_s, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
