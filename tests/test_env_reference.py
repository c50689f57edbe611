"""NavEnv's one step (``_step``, vmapped for ``batch_step``) against the code before it: the
``lstp_jax/env.py`` of commit ``BEFORE`` (two step implementations, a dict between the phases),
loaded from git next to the current modules. Same keys, same random actions: states,
observations, rewards, dones and every info field bit for bit, in training (re-spawns, new
goals, scene re-draws) and in evaluation mode. Skipped where git or that commit is not there
(a shallow clone, an sdist). Marked slow (eight rollouts to compile: ~10 min on a loaded 2-core
machine); it pins the step's semantics at the merge of the two paths, so a change that means to
alter the step retires it."""
import importlib.util
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lstp_jax.config import preset
from lstp_jax.env import NavEnv

BEFORE = "4988998e1fa25388d5a8985c051ce143029fe96c"  # the last env.py with two step implementations
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def env_before():
    try:
        src = subprocess.run(["git", "show", f"{BEFORE}:lstp_jax/env.py"], cwd=ROOT, capture_output=True,
                             text=True, timeout=30)
    except (OSError, subprocess.SubprocessError) as e:
        pytest.skip(f"no git: {e}")
    if src.returncode:
        pytest.skip(f"commit {BEFORE[:7]} not in this clone")
    name = "lstp_jax._env_before"
    spec = importlib.util.spec_from_loader(name, loader=None)
    mod = importlib.util.module_from_spec(spec)
    mod.__package__ = "lstp_jax"
    sys.modules[name] = mod  # (dataclasses look their module up)
    try:
        exec(compile(src.stdout, f"{BEFORE[:7]}:lstp_jax/env.py", "exec"), mod.__dict__)
    except ImportError as e:  # the modules it composes changed their API since
        pytest.skip(f"the old env.py no longer imports: {e}")
    yield mod
    sys.modules.pop(name, None)


def _rollout(env, batched: bool, e: int, steps: int):
    """(initial state, per-step (state, obs, reward, done, info)) of ``steps`` steps of E envs
    under uniform random actions in [-2, 2] (beyond the tanh range too)."""
    a = env.num_agents
    state, _ = env.batch_reset(jax.random.PRNGKey(0), e)

    def body(st, k):
        ka, ks = jax.random.split(k)
        act = jax.random.uniform(ka, (e, a, 2), minval=-2.0, maxval=2.0)
        out = env.batch_step(ks, st, act) if batched else jax.vmap(env.step)(jax.random.split(ks, e), st, act)
        return out[0], out

    return state, jax.jit(lambda s: jax.lax.scan(body, s, jax.random.split(jax.random.PRNGKey(1), steps)))(state)[1]


@pytest.mark.slow
@pytest.mark.parametrize("name,mode", [("single-30", "train"), ("multi-10", "train"), ("multi-10", "eval")])
def test_step_is_bit_identical_to_the_code_before(env_before, name, mode):
    cfg = preset(name).override(episode={"max_steps": 30}, robot={"dt": 1 / 15}, replay={"max_collisions": 0})
    cfg = cfg.eval_mode() if mode == "eval" else cfg
    new, old = NavEnv(cfg), env_before.NavEnv(cfg)
    e, steps = 4, 45
    for batched in ((True, False) if mode == "train" else (True,)):
        (s_new, got), (s_old, want) = _rollout(new, batched, e, steps), _rollout(old, batched, e, steps)
        assert sorted(got[4]) == sorted(want[4])  # the same info fields
        leaves_got, tree_got = jax.tree.flatten((s_new, got))
        leaves_want, tree_want = jax.tree.flatten((s_old, want))
        assert len(leaves_got) == len(leaves_want) and str(tree_got).replace("_env_before", "env") == str(
            tree_want).replace("_env_before", "env")
        for g, w in zip(leaves_got, leaves_want):
            np.testing.assert_array_equal(np.asarray(g), np.asarray(w))
        info = want[4]
        if mode == "train":  # the rare branches did run: re-spawns (one and several), re-draws
            resp = np.asarray(info["respawned"]).sum(-1)
            assert (resp >= 1).any() and np.asarray(info["truncated"]).any()
            if name == "multi-10":
                assert (resp >= 2).any()
        else:
            assert not np.asarray(info["active"][-1]).all()  # agents finished and froze
        assert np.asarray(info["collided"]).any()
        assert jnp.asarray(got[0].t).shape == (steps, e)
