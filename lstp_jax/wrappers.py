"""Gymnasium and PettingZoo front-ends of ``NavEnv`` (numpy in, numpy out).

::

    from lstp_jax.wrappers import NavGymEnv, NavVectorEnv, NavParallelEnv
    env = NavGymEnv("single-30")                  # gymnasium.Env, one robot
    envs = NavVectorEnv("single-30", num_envs=64) # gymnasium.vector.VectorEnv over batch_step
    par = NavParallelEnv("multi-10")              # pettingzoo.ParallelEnv, robot_0 .. robot_9

Also registered: ``gymnasium.make("LstpNav-v0", config="single-5")`` and
``gymnasium.make_vec("LstpNav-v0", num_envs=64, vectorization_mode="vector_entry_point")``.

Spaces (from the ``Config``; F frames, N beams):

* observation ``Dict(scans=Box(0, max_range, (F, N)), goal=Box([0, -pi], [goal_clip, pi]),
  vel=Box(...), stall=Box(...))``, float32: the policy's inputs (``Observation``); ``vel`` is the measured
  (v, w), bounded by the wheel limits: ``|rim speed| <= (v_max + w_max L / 2)(1 + slip_clip)``.
  ``stall=Box(0, (max_steps + 1) dt, (1,))`` is the stall clock in seconds (``Observation.stall``: the
  time since the goal distance last fell ``lidar.stall_progress`` below its value at the clock's
  last restart), the fifth state input of a policy trained with ``--stall-input``.
  ``gymnasium.wrappers.FlattenObservation`` makes it one vector.
* action (``action=``): ``"normalized"`` (default) ``Box(-1, 1, (2,))`` mapped to
  ``v = v_max (a0 + 1) / 2``, ``w = w_max a1`` (= tanh of the trained policy's Gaussian action);
  ``"command"``: ``Box([0, -w_max], [v_max, w_max])`` physical (v, w). Values outside are clipped.

Episodes follow the simulator's **evaluation mode** (SPEC §6: no local replay, no re-spawns):
an agent's episode *terminates* when it arrives or collides (reward and ``info["arrived"]`` /
``["collided"]`` of that step), and is *truncated* at ``episode.max_steps`` (``max_steps=``
overrides it). A finished robot of the multi-robot env stays in the scene as a static disk
(and leaves ``agents``). The vector env autoresets a finished sub-environment on the *next*
``step`` (Gymnasium's ``NEXT_STEP`` mode: that step ignores its action and returns the new
episode's first observation with reward 0). Local replay belongs to the PPO trainer
(``lstp_jax.ppo``), not to these wrappers.

Randomness: ``reset(seed=...)`` seeds a numpy generator (Gymnasium's ``np_random``) from which
the JAX key of the episode is drawn; the same seed gives the same scenes, noise and results.
The jitted reset / step functions are shared by every instance with the same config.
"""
from __future__ import annotations

import functools
import math
from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .config import Config, preset
from .env import NavEnv

__all__ = ["NavGymEnv", "NavVectorEnv", "NavParallelEnv", "make_config", "observation_space", "action_space"]

ACTIONS = ("normalized", "command")


# ------------------------------------------------------------------------------------------
# config and spaces
# ------------------------------------------------------------------------------------------
def make_config(config: str | Config = "single-30", max_steps: int | None = None) -> Config:
    """The wrappers' config: a preset name or a ``Config``, in evaluation mode, with
    ``max_steps`` if given and a 1-entry replay buffer (evaluation mode does not replay)."""
    cfg = preset(config) if isinstance(config, str) else config
    groups: dict[str, Any] = {"episode": {"mode": "eval"}, "replay": {"buffer_len": 1}}
    if max_steps is not None:
        groups["episode"]["max_steps"] = int(max_steps)
    return cfg.override(**groups)


def observation_space(config: Config) -> spaces.Dict:
    """The Dict observation space of one agent (see the module docstring)."""
    lid, rb, dy = config.lidar, config.robot, config.dynamics
    rim = (rb.v_max + rb.w_max * dy.wheel_separation / 2) * (1 + dy.slip_clip)
    w_bound = 2 * rim / dy.wheel_separation
    f32 = np.float32
    return spaces.Dict({
        "scans": spaces.Box(f32(0.0), f32(lid.max_range), (lid.frames, lid.beam_count), f32),
        "goal": spaces.Box(np.array([0.0, -math.pi], f32), np.array([lid.goal_clip, math.pi], f32), dtype=f32),
        "vel": spaces.Box(np.array([-rim, -w_bound], f32), np.array([rim, w_bound], f32), dtype=f32),
        "stall": spaces.Box(f32(0.0), f32((config.episode.max_steps + 1) * rb.dt), (1,), f32),
    })


def action_space(config: Config, action: str = "normalized") -> spaces.Box:
    """The Box action space of one agent: ``normalized`` [-1, 1]^2 or physical ``command``."""
    if action == "normalized":
        return spaces.Box(-1.0, 1.0, (2,), np.float32)
    if action == "command":
        rb = config.robot
        return spaces.Box(np.array([0.0, -rb.w_max], np.float32), np.array([rb.v_max, rb.w_max], np.float32),
                          dtype=np.float32)
    raise ValueError(f"unknown action {action!r}; allowed: {', '.join(ACTIONS)}")


def to_command(action: np.ndarray, config: Config, kind: str) -> np.ndarray:
    """Actions (..., 2) of ``kind`` -> clipped physical (v, w) float32."""
    a = np.asarray(action, np.float32)
    if a.shape[-1:] != (2,):
        raise ValueError(f"an action is (v, w)-like of shape (..., 2); got {a.shape}")
    rb = config.robot
    if kind == "normalized":
        a = np.clip(a, -1.0, 1.0)
        return np.stack([rb.v_max * (a[..., 0] + 1.0) / 2.0, rb.w_max * a[..., 1]], -1).astype(np.float32)
    return np.stack([np.clip(a[..., 0], 0.0, rb.v_max), np.clip(a[..., 1], -rb.w_max, rb.w_max)], -1).astype(np.float32)


def _key(rng: np.random.Generator) -> jax.Array:
    return jax.random.PRNGKey(int(rng.integers(0, 2 ** 32, dtype=np.uint64)))


def _obs_np(obs, sl=None) -> dict[str, np.ndarray]:
    """Observation pytree (host numpy arrays) -> dict, fresh arrays (optionally indexed)."""
    pick = (lambda a: np.array(a if sl is None else a[sl], np.float32))
    return {"scans": pick(obs.scans), "goal": pick(obs.goal), "vel": pick(obs.vel), "stall": pick(obs.stall[..., None])}


# ------------------------------------------------------------------------------------------
# compiled functions, shared per config
# ------------------------------------------------------------------------------------------
_OUT_INFO = ("arrived", "collided", "clearance", "ep_steps")


@functools.lru_cache(maxsize=16)
def _single(config: Config):
    """jit(reset), jit(step) of one environment (all its agents)."""
    env = NavEnv(config)

    def reset(key):
        k_next, k = jax.random.split(key)
        state, obs = env.reset(k)
        return k_next, state, obs

    def step(key, state, cmd):
        k_next, k = jax.random.split(key)
        active = state.active
        state, obs, rew, done, info = env.step_command(k, state, cmd)
        out = {n: info[n] for n in _OUT_INFO}
        out["terminated"] = info["terminated"] & active
        out["truncated"] = info["truncated"]
        return k_next, state, obs, rew, out

    return jax.jit(reset), jax.jit(step, donate_argnums=(1,))


@functools.lru_cache(maxsize=16)
def _batched(config: Config, num_envs: int, chunk: int):
    """jit(step), jit(reset_into) and the state shapes of ``num_envs`` environments.

    Resets (the first one and the autoresets) go through ``reset_into``: fresh scenes for up to
    ``chunk`` sub-environments at once, scattered into the batch, so the costly scene draw is
    compiled once (for ``chunk`` scenes) and an autoreset costs what the finished
    sub-environments need, not a redraw of the whole batch."""
    env = NavEnv(config)

    def step(key, state, cmd):
        k_next, k = jax.random.split(key)
        active = state.active[:, 0]
        state, obs, rew, done, info = env.batch_step_command(k, state, cmd)
        out = {n: info[n][:, 0] for n in _OUT_INFO}
        term = info["terminated"][:, 0] & active
        trunc = info["truncated"][:, 0] & ~term
        return k_next, state, obs, rew[:, 0], term, trunc, out

    def reset_into(keys, idx, state, obs):  # keys (num_envs, 2); idx (chunk,), num_envs = padding
        fresh, fresh_obs = jax.vmap(env.reset)(keys[jnp.minimum(idx, num_envs - 1)])
        put = lambda old, new: old.at[idx].set(new, mode="drop")  # noqa: E731
        return jax.tree.map(put, state, fresh), jax.tree.map(put, obs, fresh_obs)

    shapes = jax.eval_shape(lambda k: jax.vmap(env.reset)(jax.random.split(k, num_envs)), jax.random.PRNGKey(0))
    return jax.jit(step, donate_argnums=(1,)), jax.jit(reset_into, donate_argnums=(2, 3)), shapes


def _single_agent(config: Config, who: str) -> None:
    if config.world.num_agents != 1:
        raise ValueError(f"{who} drives one robot; config {config.name!r} has {config.world.num_agents} "
                         f"agents (use NavParallelEnv for multi-robot presets)")


# ------------------------------------------------------------------------------------------
# Gymnasium: one robot
# ------------------------------------------------------------------------------------------
class NavGymEnv(gymnasium.Env):
    """``gymnasium.Env`` of one robot (a 1-agent preset such as ``single-5`` / ``single-30``).

    ``info``: ``arrived``, ``collided`` (this step), ``clearance`` (m to the nearest obstacle
    or robot) and ``ep_steps``.
    """

    metadata = {"render_modes": []}

    def __init__(self, config: str | Config = "single-30", action: str = "normalized",
                 max_steps: int | None = None, render_mode: str | None = None):
        self.config = make_config(config, max_steps)
        _single_agent(self.config, "NavGymEnv")
        self.action_kind = action
        self.observation_space = observation_space(self.config)
        self.action_space = action_space(self.config, action)
        self.render_mode = render_mode
        self._reset_fn, self._step_fn = _single(self.config)
        self._key = None
        self._state = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._key, self._state, obs = self._reset_fn(_key(self.np_random))
        return _obs_np(jax.device_get(obs), 0), {}

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        cmd = to_command(action, self.config, self.action_kind).reshape(1, 2)
        self._key, self._state, obs, rew, info = self._step_fn(self._key, self._state, cmd)
        obs, rew, info = jax.device_get((obs, rew, info))
        out = {"arrived": bool(info["arrived"][0]), "collided": bool(info["collided"][0]),
               "clearance": float(info["clearance"][0]), "ep_steps": int(info["ep_steps"][0])}
        return (_obs_np(obs, 0), float(rew[0]), bool(info["terminated"][0]), bool(info["truncated"][0]), out)


# ------------------------------------------------------------------------------------------
# Gymnasium vector: many single-robot environments in one jitted batch_step
# ------------------------------------------------------------------------------------------
class NavVectorEnv(VectorEnv):
    """``gymnasium.vector.VectorEnv`` of ``num_envs`` one-robot environments stepped together by
    ``NavEnv.batch_step_command`` (the command-level ``batch_step``) in one jitted call, with
    ``NEXT_STEP`` autoreset. Observations are dicts of (num_envs, ...) arrays; ``info`` holds
    (num_envs,) arrays ``arrived``, ``collided``, ``clearance``, ``ep_steps`` (with Gymnasium's
    ``_name`` masks)."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, config: str | Config = "single-30", num_envs: int = 16, action: str = "normalized",
                 max_steps: int | None = None, render_mode: str | None = None, reset_chunk: int | None = None):
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.config = make_config(config, max_steps)
        _single_agent(self.config, "NavVectorEnv")
        self.num_envs = E = int(num_envs)
        self.reset_chunk = int(reset_chunk) if reset_chunk else min(E, max(4, E // 16))
        self.action_kind = action
        self.single_observation_space = observation_space(self.config)
        self.single_action_space = action_space(self.config, action)
        self.observation_space = batch_space(self.single_observation_space, E)
        self.action_space = batch_space(self.single_action_space, E)
        self.render_mode = render_mode
        self._step_fn, self._reset_into, self._shapes = _batched(self.config, E, self.reset_chunk)
        self._key = self._state = None
        self._needs_reset = np.zeros(E, bool)

    def _reset_envs(self, keys, which: np.ndarray, state, obs):
        """Fresh episodes for the sub-environments ``which`` (indices), ``reset_chunk`` at a time."""
        R = self.reset_chunk
        for s in range(0, len(which), R):
            idx = np.full(R, self.num_envs, np.int32)  # padding: dropped by the scatter
            part = which[s:s + R]
            idx[:len(part)] = part
            state, obs = self._reset_into(keys, idx, state, obs)
        return state, obs

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        if isinstance(seed, (list, tuple)):  # one seed per sub-environment
            if len(seed) != self.num_envs:
                raise ValueError(f"{len(seed)} seeds for {self.num_envs} environments")
            super().reset(seed=seed[0])
            keys = jnp.stack([jax.random.PRNGKey(int(s)) for s in seed])
            self._key = _key(self.np_random)
        else:
            super().reset(seed=seed)
            self._key, keys = self._split(_key(self.np_random))
        blank = jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), self._shapes)
        self._state, obs = self._reset_envs(keys, np.arange(self.num_envs), *blank)
        self._needs_reset[:] = False
        return _obs_np(jax.device_get(obs), (slice(None), 0)), {}

    def _split(self, key):
        """(next key, num_envs reset keys)."""
        k_next, k = jax.random.split(key)
        return k_next, jax.random.split(k, self.num_envs)

    def step(self, actions):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        cmd = to_command(actions, self.config, self.action_kind).reshape(self.num_envs, 1, 2)
        self._key, state, obs, rew, term, trunc, info = self._step_fn(self._key, self._state, cmd)
        reset = self._needs_reset
        if reset.any():  # NEXT_STEP autoreset: these return their new episode's first observation
            self._key, keys = self._split(self._key)
            state, obs = self._reset_envs(keys, np.flatnonzero(reset), state, obs)
        self._state = state
        obs, rew, term, trunc, info = jax.device_get((obs, rew, term, trunc, info))
        keep = ~reset
        term, trunc = np.array(term, bool) & keep, np.array(trunc, bool) & keep
        self._needs_reset = term | trunc
        infos: dict[str, Any] = {}
        for n in _OUT_INFO:
            infos[n] = np.where(keep, info[n], np.zeros_like(info[n]))
            infos["_" + n] = np.ones(self.num_envs, bool)
        return (_obs_np(obs, (slice(None), 0)), np.where(keep, rew, 0.0).astype(np.float32), term, trunc, infos)


# ------------------------------------------------------------------------------------------
# PettingZoo: the multi-robot presets
# ------------------------------------------------------------------------------------------
try:
    from pettingzoo import ParallelEnv as _ParallelBase
except ImportError:  # pragma: no cover - pettingzoo is optional
    _ParallelBase = object


class NavParallelEnv(_ParallelBase):
    """``pettingzoo.ParallelEnv`` of all the robots of one scene (e.g. ``multi-10``): agents
    ``robot_0`` ... ; actions for the live agents (missing ones count as a zero command);
    an agent leaves ``agents`` once it terminated (arrived / collided) or was truncated.
    ``infos[agent]``: ``arrived``, ``collided``, ``clearance``, ``ep_steps``."""

    metadata = {"name": "lstp_nav_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(self, config: str | Config = "multi-10", action: str = "normalized",
                 max_steps: int | None = None, render_mode: str | None = None):
        if _ParallelBase is object:
            raise ImportError("NavParallelEnv needs pettingzoo: pip install -e '.[gym]'")
        self.config = make_config(config, max_steps)
        self.action_kind = action
        n = self.config.world.num_agents
        self.possible_agents = [f"robot_{i}" for i in range(n)]
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        # one space object per agent (seeded separately), always the same object
        self.observation_spaces = {a: observation_space(self.config) for a in self.possible_agents}
        self.action_spaces = {a: action_space(self.config, action) for a in self.possible_agents}
        self.render_mode = render_mode
        self._reset_fn, self._step_fn = _single(self.config)
        self._rng = np.random.default_rng()
        self._key = self._state = None

    def observation_space(self, agent: str) -> spaces.Dict:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self.action_spaces[agent]

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._key, self._state, obs = self._reset_fn(_key(self._rng))
        obs = jax.device_get(obs)
        self.agents = list(self.possible_agents)
        return ({a: _obs_np(obs, i) for i, a in enumerate(self.agents)}, {a: {} for a in self.agents})

    def step(self, actions: dict):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        a = np.zeros((len(self.possible_agents), 2), np.float32)
        if self.action_kind == "normalized":
            a[:, 0] = -1.0  # zero speed
        for agent, act in actions.items():
            if agent in self.agents:
                a[self._index[agent]] = act
        cmd = to_command(a, self.config, self.action_kind)
        self._key, self._state, obs, rew, info = self._step_fn(self._key, self._state, cmd)
        obs, rew, info = jax.device_get((obs, rew, info))
        live = self.agents
        observations, rewards, terms, truncs, infos = {}, {}, {}, {}, {}
        for agent in live:
            i = self._index[agent]
            observations[agent] = _obs_np(obs, i)
            rewards[agent] = float(rew[i])
            terms[agent] = bool(info["terminated"][i])
            truncs[agent] = bool(info["truncated"][i]) and not terms[agent]
            infos[agent] = {"arrived": bool(info["arrived"][i]), "collided": bool(info["collided"][i]),
                            "clearance": float(info["clearance"][i]), "ep_steps": int(info["ep_steps"][i])}
        self.agents = [g for g in live if not (terms[g] or truncs[g])]
        return observations, rewards, terms, truncs, infos

    def close(self) -> None:
        pass


# ------------------------------------------------------------------------------------------
# registration
# ------------------------------------------------------------------------------------------
if "LstpNav-v0" not in gymnasium.registry:
    gymnasium.register("LstpNav-v0", entry_point="lstp_jax.wrappers:NavGymEnv",
                       vector_entry_point="lstp_jax.wrappers:NavVectorEnv", kwargs={"config": "single-30"})
