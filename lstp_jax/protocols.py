"""The paper's evaluation protocols (SPEC §9): protocols, evaluation configs, episode keys,
scene sampling and the notes printed under a protocol's tables.

Used by ``lstp_jax.evaluate`` (the evaluation loop and its CLI), ``lstp_jax.feasibility``,
``pybullet_check.eval``, the benchmarks and the notebooks, so that every one of them sees the
same scenes for the same seed.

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

Seeds (disjoint from training)
------------------------------
Training uses ``PRNGKey(seed)`` with small seeds. Evaluation derives everything from
``base = PRNGKey(10_000 + seed)`` (``EVAL_SEED_BASE``): episode e uses ``k = fold_in(base, e)``;
its scene is drawn from ``fold_in(fold_in(k, 0), attempt)`` (attempt 0, 1, ... until the
placement constraints are met), its reset noise from ``fold_in(k, 1)`` and the step at time t from
``fold_in(fold_in(k, 2), t)`` (split into the simulator's key and the action-sampling key).
So an episode's result depends only on (seed, episode, policy), not on the batching, and every
policy of one command sees the same scenes.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .config import Config, preset
from .scenario import ScenarioError, sample_scene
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
    protocol preset's world and collision criterion (a policy trained with a collision margin,
    ``TrainConfig.collision_distance``, is measured at contact like every other), T_max in
    ``base``'s control steps, evaluation mode.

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
        reward=dataclasses.replace(base.reward, collision_distance=ref.reward.collision_distance),
        episode=dataclasses.replace(base.episode, max_steps=steps),
        replay=dataclasses.replace(base.replay, buffer_len=1))
    return cfg.eval_mode().validate()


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
