"""Gymnasium / PettingZoo wrappers (``lstp_jax.wrappers``): the ecosystems' own checkers, and
the episode semantics (termination, truncation, NEXT_STEP autoreset, seeding).

Three compiled configs in all (each env reuses the jitted functions of its config): single-5
(one env, and a 4-env batch) and multi-10, all with short episodes.
"""
from __future__ import annotations

import warnings

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")
pettingzoo = pytest.importorskip("pettingzoo")

from gymnasium.utils.env_checker import check_env, data_equivalence  # noqa: E402
from pettingzoo.test import parallel_api_test, parallel_seed_test  # noqa: E402

from lstp_jax.wrappers import NavGymEnv, NavParallelEnv, NavVectorEnv, make_config, to_command  # noqa: E402

SINGLE = dict(config="single-5", max_steps=120)
MULTI = dict(config="multi-10", max_steps=150)
E = 4


def _no_warnings(record):
    msgs = [str(w.message) for w in record]
    return [m for m in msgs if "donated buffers" not in m]


def test_gym_check_env():
    env = gymnasium.make("LstpNav-v0", **SINGLE)
    assert isinstance(env.unwrapped, NavGymEnv)
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert _no_warnings(rec) == []
    sp = env.observation_space
    cfg = make_config("single-5")
    assert sp["scans"].shape == (cfg.lidar.frames, cfg.lidar.beam_count) and sp["scans"].high.max() == 4.0
    assert env.action_space.shape == (2,)


def test_gym_episode_ends():
    env = NavGymEnv(**SINGLE, action="command")
    obs, _ = env.reset(seed=3)
    # standing still: truncated exactly at max_steps, never terminated
    for t in range(1, SINGLE["max_steps"] + 1):
        obs, rew, term, trunc, info = env.step(np.array([0.0, 0.0]))
        assert obs in env.observation_space and isinstance(rew, float) and not term
        assert trunc == (t == SINGLE["max_steps"]), t
        # the stall clock in seconds: it runs while the robot stands (no progress), closed form t dt
        np.testing.assert_allclose(obs["stall"], [t * env.config.robot.dt], rtol=1e-6)
    assert info["ep_steps"] == SINGLE["max_steps"]
    # full speed ahead: the episode terminates (a collision, or an arrival) and says which
    env.reset(seed=5)
    for _ in range(SINGLE["max_steps"]):
        obs, rew, term, trunc, info = env.step(np.array([1.0, 0.3]))
        if term or trunc:
            break
    assert term == (info["arrived"] or info["collided"])
    if info["collided"]:
        assert rew < 0
    # normalised actions: [-1, 1] -> [0, v_max] x [-w_max, w_max]
    cfg = env.config
    np.testing.assert_allclose(to_command(np.array([[-1, -1], [1, 1], [0, 0.5]]), cfg, "normalized"),
                               [[0, -cfg.robot.w_max], [cfg.robot.v_max, cfg.robot.w_max],
                                [cfg.robot.v_max / 2, cfg.robot.w_max / 2]], rtol=1e-6)
    with pytest.raises(ValueError, match="NavParallelEnv"):
        NavGymEnv("multi-10")


def test_vector_env_spaces_autoreset_and_seeds():
    envs = gymnasium.make_vec("LstpNav-v0", num_envs=E, vectorization_mode="vector_entry_point", **SINGLE)
    assert isinstance(envs, NavVectorEnv) and envs.metadata["autoreset_mode"].name == "NEXT_STEP"
    envs = gymnasium.wrappers.vector.RecordEpisodeStatistics(envs)
    obs, _ = envs.reset(seed=11)
    assert obs in envs.observation_space and obs["scans"].shape == (E, 5, 130)
    first = obs
    stop = np.zeros((E, 2), np.float32)
    stop[:, 0] = -1.0  # normalised: v = 0, w = 0
    for t in range(1, SINGLE["max_steps"] + 1):
        obs, rew, term, trunc, info = envs.step(stop)
        assert obs in envs.observation_space and rew.shape == (E,) and not term.any()
        assert trunc.all() == (t == SINGLE["max_steps"]) and trunc.any() == trunc.all()
    assert np.array_equal(info["_episode"], np.ones(E, bool)) and (info["episode"]["l"] == SINGLE["max_steps"]).all()
    # the next step resets every sub-environment (its action is ignored): new scenes
    obs, rew, term, trunc, info = envs.step(np.ones((E, 2), np.float32))
    assert not term.any() and not trunc.any() and (rew == 0).all()
    assert not np.allclose(obs["goal"], first["goal"]) and (obs["vel"] == 0).all()
    # same seed, same actions -> same results; a per-env seed list works
    raw = envs.unwrapped
    runs = []
    for _ in range(2):
        o, _ = raw.reset(seed=11)
        steps = [raw.step(np.tile([[0.5, 0.2]], (E, 1)).astype(np.float32)) for _ in range(5)]
        runs.append((o, steps))
    assert data_equivalence(runs[0], runs[1]) and data_equivalence(runs[0][0], first)
    o, _ = raw.reset(seed=[1, 2, 3, 4])
    assert o in raw.observation_space and not np.allclose(o["goal"][0], o["goal"][1])
    # driving: collisions terminate single sub-environments, which then reset alone
    raw.reset(seed=2)
    ended = np.zeros(E, bool)
    for _ in range(SINGLE["max_steps"]):
        _, _, term, trunc, info = raw.step(np.tile([[1.0, 0.1]], (E, 1)).astype(np.float32))
        assert np.array_equal(term, info["arrived"] | info["collided"])
        ended |= term
    assert ended.any()


def test_pettingzoo_parallel_api_and_seed():
    env = NavParallelEnv(**MULTI)
    assert len(env.possible_agents) == 10
    parallel_api_test(env, num_cycles=MULTI["max_steps"] + 10)
    parallel_seed_test(lambda: NavParallelEnv(**MULTI), num_cycles=60)
    # a finished robot leaves `agents`; the others keep going
    obs, _ = env.reset(seed=1)
    assert set(obs) == set(env.possible_agents)
    for _ in range(MULTI["max_steps"]):
        acts = {a: np.array([1.0, 0.0], np.float32) for a in env.agents}
        obs, rew, term, trunc, info = env.step(acts)
        assert set(obs) == set(acts)
        gone = {a for a in acts if term[a] or trunc[a]}
        assert set(env.agents) == set(acts) - gone
        if 0 < len(env.agents) < 10:
            break
    assert 0 < len(env.agents) < 10
