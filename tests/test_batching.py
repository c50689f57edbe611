"""lstp_jax.batching: conditional work hoisted out of vmap, and vmap(env.step) against the
naive per-environment step (every re-draw computed, then selected)."""
import jax
import jax.numpy as jnp
import numpy as np

from lstp_jax import dynamics
from lstp_jax.batching import cond_any, lazy_where, tree_where
from lstp_jax.config import preset
from lstp_jax.env import NavEnv


def test_lazy_where_matches_where_unbatched_and_batched():
    fn = lambda x, k: {"a": x * 2.0 + k, "b": jnp.sin(x)}
    old = lambda x: {"a": x, "b": -x}
    x = jnp.linspace(-1.0, 1.0, 12).reshape(4, 3)
    pred = jnp.array([True, False, False, True])
    want = jax.vmap(lambda p, xx: tree_where(p, fn(xx, 1.0), old(xx)))(pred, x)
    got = jax.jit(jax.vmap(lambda p, xx: lazy_where(p, fn, old(xx), xx, 1.0)))(pred, x)
    for k in want:
        np.testing.assert_array_equal(np.asarray(got[k]), np.asarray(want[k]))
    one = lazy_where(jnp.array(False), fn, old(x[0]), x[0], 1.0)
    np.testing.assert_array_equal(np.asarray(one["b"]), -np.asarray(x[0]))
    # nothing needed anywhere: the old values, bit for bit
    none = jax.vmap(lambda p, xx: lazy_where(p, fn, old(xx), xx, 1.0))(jnp.zeros(4, bool), x)
    np.testing.assert_array_equal(np.asarray(none["a"]), np.asarray(x))


def test_lazy_where_runs_the_branch_only_when_needed():
    """Under vmap the costly branch sits inside one lax.cond on any(pred): count its calls."""
    calls = []

    def fn(x):
        jax.debug.callback(lambda: calls.append(1))
        return x + 1.0

    f = jax.jit(jax.vmap(lambda p, x: lazy_where(p, fn, x, x)))
    x = jnp.zeros(5)
    jax.block_until_ready(f(jnp.zeros(5, bool), x))
    assert len(calls) == 0
    out = f(jnp.array([False, True, False, False, False]), x)
    jax.block_until_ready(out)
    assert len(calls) >= 1
    np.testing.assert_array_equal(np.asarray(out), [0, 1, 0, 0, 0])


def test_cond_any_batched_takes_true_branch_for_all():
    f_true = lambda x: x * 10.0
    f_false = lambda x: x * 10.0 + 0.0 * x  # equal where pred is False, as required
    x = jnp.arange(4.0)
    got = jax.vmap(lambda p, xx: cond_any(p, f_true, f_false, xx))(jnp.array([False, True, False, False]), x)
    np.testing.assert_array_equal(np.asarray(got), np.asarray(x) * 10.0)
    assert float(cond_any(jnp.array(False), lambda v: v + 1, lambda v: v - 1, jnp.float32(0))) == -1.0


def test_vmapped_step_equals_the_naive_auto_reset():
    """vmap(env.step) (re-draws hoisted) gives what the plain per-environment step gives when
    every branch is computed and selected with jnp.where (the code before the hoisting): over 90
    steps with re-spawns, new goals and two scene re-draws (T_max = 40). Bit for bit except the
    LiDAR frames of a freshly drawn scene (<= 1e-5 m: XLA fuses the reset's ray cast differently
    inside a cond)."""
    env = NavEnv(preset("multi-10").override(episode={"max_steps": 40}, robot={"dt": 1 / 15},
                                             replay={"max_collisions": 0}))
    e = 4

    def naive_step(key, state, action):
        k_step, k_reset = jax.random.split(key)
        c = dynamics.command_from_action(action, env.config.robot.v_max, env.config.robot.w_max)
        mid = env._move(k_step, state, c)
        need = mid.respawned | mid.new_goal
        seq = env._respawn(mid, state.scene, sequential=True)
        par = env._respawn(mid, state.scene, sequential=False)
        mid = tree_where(jnp.sum(need) >= 2, seq, par)
        st, obs, r, d, info = env._finish(state, mid)
        fresh = env.reset(k_reset)
        st, obs = tree_where(info["truncated"][0], fresh, (st, obs))
        return st, obs, r, d, info

    state, _ = env.batch_reset(jax.random.PRNGKey(0), e)

    def run(step):
        def body(st, k):
            ka, ks = jax.random.split(k)
            a = jnp.stack([jnp.full((e, 10), 3.0), jax.random.normal(ka, (e, 10)) * 2], -1)
            st, obs, r, d, info = jax.vmap(step)(jax.random.split(ks, e), st, a)
            return st, (st.pos, st.scene.obstacles.pos, obs.scans, r, info["respawned"], info["truncated"])
        return jax.jit(lambda s: jax.lax.scan(body, s, jax.random.split(jax.random.PRNGKey(1), 90)))(state)[1]

    got, want = run(env.step), run(naive_step)
    for i, (g, w) in enumerate(zip(got, want)):
        if i == 2:  # scans: a re-drawn scene's first scan is compiled inside the cond (float rounding)
            np.testing.assert_allclose(np.asarray(g), np.asarray(w), rtol=0, atol=1e-5)
        else:  # poses, obstacles, rewards, events: bit for bit
            np.testing.assert_array_equal(np.asarray(g), np.asarray(w))
    resp, trunc = np.asarray(want[4]), np.asarray(want[5])
    assert resp.any() and (resp.sum(-1) >= 2).any() and trunc[:, :, 0].sum() >= e
