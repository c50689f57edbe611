"""NavEnv: API, determinism, batching, robustness, evaluation mode and local replay."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lstp_jax import dynamics
from lstp_jax.config import preset
from lstp_jax.env import NavEnv
from lstp_jax.scenario import scene_from_dict

FORWARD = dynamics.action_from_command(jnp.array([[1.0, 0.0]]), 1.0, np.pi)  # full speed ahead


def wall_scene(cfg, agents):
    """A cube 1 m wide centred at x = 2 in front of agent 0; other agents wherever given."""
    return scene_from_dict({"arena": [8, 8], "obstacles": [{"shape": "cube", "x": 2.0, "y": 0.0, "yaw": 0.0}],
                            "agents": agents}, cfg)


@pytest.fixture(scope="module")
def multi():
    env = NavEnv(preset("multi-10").override(episode={"max_steps": 200}))
    return env, jax.jit(env.reset), jax.jit(env.step)


def test_api_shapes(multi):
    env, reset, step = multi
    state, obs = reset(jax.random.PRNGKey(0))
    chex.assert_shape(obs.scans, (10, 5, 130))
    chex.assert_shape([obs.goal, obs.vel], (10, 2))
    chex.assert_tree_all_finite(obs)
    assert float(obs.scans.min()) >= 0 and float(obs.scans.max()) <= 4.0
    # fresh frame stack: the first scan repeated
    np.testing.assert_array_equal(obs.scans[:, 0], obs.scans[:, 4])
    state, obs2, r, done, info = step(jax.random.PRNGKey(1), state, jnp.zeros((10, 2)))
    np.testing.assert_array_equal(obs2.scans[:, :4], obs.scans[:, 1:])  # oldest first, shifted
    chex.assert_shape([r, done] + [info[k] for k in ("arrived", "collided", "truncated", "terminated",
                                                      "clearance", "active", "invalid_action")], (10,))
    chex.assert_trees_all_equal_shapes_and_dtypes(state, reset(jax.random.PRNGKey(3))[0])
    g = np.asarray(obs2.goal)
    assert (g[:, 0] > 0).all() and (g[:, 0] <= 4).all() and (np.abs(g[:, 1]) <= np.pi).all()


def test_goal_features_hand_computed():
    cfg = preset("single-5").without_noise()
    agent = {"x": 1.0, "y": 1.0, "yaw": np.pi / 2, "goal": [0.0, 1.0]}
    env = NavEnv(cfg, scene_from_dict({"obstacles": [], "agents": [agent]}, cfg))
    _, obs = env.reset(jax.random.PRNGKey(0))
    np.testing.assert_allclose(obs.goal[0], [1.0, np.pi / 2], atol=1e-6)  # goal on the left
    np.testing.assert_allclose(obs.scans, 4.0)  # empty world reads max range exactly


def test_determinism(multi):
    env, reset, step = multi

    def run(seed):
        key = jax.random.PRNGKey(seed)
        state, _ = reset(key)
        for i in range(20):
            a = jax.random.normal(jax.random.fold_in(key, i), (10, 2))
            state, obs, r, d, _ = step(jax.random.fold_in(key, 100 + i), state, a)
        return np.asarray(state.pos), np.asarray(obs.scans)

    p1, s1 = run(7)
    p2, s2 = run(7)
    p3, _ = run(8)
    np.testing.assert_array_equal(p1, p2)
    np.testing.assert_array_equal(s1, s2)
    assert not np.allclose(p1, p3)


@pytest.mark.parametrize("name,steps", [("single-30", 1250), ("multi-10", 300)])
def test_no_nan_over_random_steps_vmapped(name, steps):
    """8 environments x 1250 steps (10,000 env steps) of single-30 and 8 x 300 of multi-10, with
    short episodes so that re-draws and replays happen too."""
    env = NavEnv(preset(name).override(episode={"max_steps": 120}))
    a = env.num_agents
    state, _ = env.batch_reset(jax.random.PRNGKey(0), 8)

    @jax.jit
    def run(state, key):
        def body(s, k):
            ka, ks = jax.random.split(k)
            s, obs, r, d, info = env.batch_step(ks, s, 2.0 * jax.random.normal(ka, (8, a, 2)))
            bad = (~jnp.isfinite(obs.scans).all() | ~jnp.isfinite(obs.goal).all() | ~jnp.isfinite(obs.vel).all()
                   | ~jnp.isfinite(r).all() | ~jnp.isfinite(s.pos).all())
            return s, (bad, info["collided"].sum(), info["restored"].sum(), info["respawned"].sum(),
                       jnp.any(s.t == 0))
        return jax.lax.scan(body, state, jax.random.split(key, steps))

    state, (bad, coll, rest, resp, redrawn) = run(state, jax.random.PRNGKey(1))
    assert not bool(bad.any())
    assert int(coll.sum()) > 0 and int(rest.sum()) > 0 and int(resp.sum()) > 0
    assert int(redrawn.sum()) == steps // 120  # the scene was re-drawn at every max_steps
    assert bool(jnp.all(state.t < 120))


def test_replay_restores_state_from_n_steps_earlier():
    cfg = preset("single-5").without_noise().override(replay={"buffer_len": 20})
    agents = [{"x": 0.0, "y": 0.0, "yaw": 0.0, "goal": [0.0, 3.5]},
              {"x": -2.0, "y": -3.0, "yaw": 0.0, "goal": [-2.0, 3.0]}]
    cfg = cfg.override(world={"num_agents": 2})
    env = NavEnv(cfg, wall_scene(cfg, agents))
    step = jax.jit(env.step)
    state, _ = env.reset(jax.random.PRNGKey(0))
    act = jnp.concatenate([FORWARD, FORWARD])
    history = [state]
    for i in range(200):
        prev = state
        state, obs, r, done, info = step(jax.random.PRNGKey(i), state, act)
        if bool(info["collided"][0]):
            break
        history.append(state)
    else:
        pytest.fail("agent 0 never reached the wall")
    assert bool(info["restored"][0]) and not bool(info["respawned"][0])
    progress = float(prev.dist[0] - np.linalg.norm(prev.goal[0] - history[-1].pos[0]))
    assert float(r[0]) == pytest.approx(-2.0 + 3.5 * progress, abs=0.05)
    target = history[-20]  # the state N = 20 steps before the colliding step
    np.testing.assert_allclose(state.pos[0], target.pos[0], atol=1e-6)
    np.testing.assert_allclose(state.yaw[0], target.yaw[0], atol=1e-6)
    np.testing.assert_allclose(state.vel[0], target.vel[0], atol=1e-6)
    np.testing.assert_allclose(state.frames[0], target.frames[0], atol=1e-6)
    # the other agent is untouched by agent 0's restore: it moved exactly as free motion predicts
    assert not bool(info["restored"][1])
    wheels, vel, lat = dynamics.drive(jax.random.PRNGKey(0), prev.wheels[1:], jnp.array([[1.0, 0.0]]), cfg.robot, cfg.dynamics)
    p, y = dynamics.arc_pose(prev.pos[1:], prev.yaw[1:], vel, lat, cfg.robot.dt)
    np.testing.assert_allclose(state.pos[1], p[0], atol=1e-6)
    np.testing.assert_allclose(state.vel[1], vel[0], atol=1e-6)
    # the robot never penetrated the cube (motion is cut at contact)
    assert float(info["clearance"][0]) >= -1e-4


def test_respawn_after_k_collisions():
    cfg = preset("single-5").without_noise().override(replay={"buffer_len": 10, "max_collisions": 3})
    env = NavEnv(cfg, wall_scene(cfg, [{"x": 0.0, "y": 0.0, "yaw": 0.0, "goal": [0.0, 3.5]}]))
    step = jax.jit(env.step)
    state, _ = env.reset(jax.random.PRNGKey(0))
    events = []
    for i in range(600):
        state, obs, r, done, info = step(jax.random.PRNGKey(i), state, FORWARD)
        if bool(info["collided"][0]):
            events.append((bool(info["restored"][0]), bool(info["respawned"][0]), int(state.collisions[0])))
        if events and events[-1][1]:
            break
    assert events[:3] == [(True, False, 1), (True, False, 2), (True, False, 3)]
    assert events[3] == (False, True, 0)  # the 4th collision (> K = 3) re-spawns
    assert not np.allclose(state.pos[0], [1.32, 0.0], atol=0.05)
    np.testing.assert_array_equal(obs.scans[0, 0], obs.scans[0, -1])  # fresh frame stack
    assert float(np.linalg.norm(state.goal[0] - state.pos[0])) >= 3.0 - 1e-5


def test_new_goal_on_arrival():
    cfg = preset("single-5").without_noise().override(reward={"arrival_radius": 0.3})
    env = NavEnv(cfg, scene_from_dict({"obstacles": [], "agents": [{"x": 0.0, "y": 0.0, "yaw": 0.0, "goal": [1.0, 0.0]}]}, cfg))
    step = jax.jit(env.step)
    state, _ = env.reset(jax.random.PRNGKey(0))
    for i in range(200):
        state, obs, r, done, info = step(jax.random.PRNGKey(i), state, FORWARD)
        if bool(info["arrived"][0]):
            break
    assert bool(info["arrived"][0]) and bool(done[0]) and bool(info["terminated"][0])
    assert float(r[0]) == 2.0
    assert not np.allclose(state.goal[0], [1.0, 0.0])
    assert float(np.linalg.norm(state.goal[0] - state.pos[0])) >= 3.0 - 1e-5


def test_eval_mode_freezes_finished_agents():
    cfg = preset("single-5").without_noise().override(world={"num_agents": 2}).eval_mode()
    agents = [{"x": 0.0, "y": 0.0, "yaw": 0.0, "goal": [0.0, 3.5]},
              {"x": -2.0, "y": 2.0, "yaw": 0.0, "goal": [-2.0, -2.0]}]
    env = NavEnv(cfg, wall_scene(cfg, agents))
    step = jax.jit(env.step)
    state, _ = env.reset(jax.random.PRNGKey(0))
    act = jnp.concatenate([FORWARD, FORWARD])
    hit_at = None
    for i in range(150):
        state, obs, r, done, info = step(jax.random.PRNGKey(i), state, act)
        if hit_at is None and bool(info["collided"][0]):
            hit_at, frozen = i, np.asarray(state.pos[0])
    assert hit_at is not None
    assert not bool(state.active[0]) and bool(state.active[1])
    np.testing.assert_allclose(state.pos[0], frozen)  # stays where it collided, a static disk
    assert int(state.collisions[0]) == 1


def test_truncation_redraws_scene():
    env = NavEnv(preset("single-5").override(episode={"max_steps": 5}))
    state, _ = env.reset(jax.random.PRNGKey(0))
    step = jax.jit(env.step)
    obs0 = np.asarray(state.scene.obstacles.pos)
    for i in range(5):
        state, obs, r, done, info = step(jax.random.PRNGKey(i), state, jnp.zeros((1, 2)))
    assert bool(info["truncated"][0]) and not bool(info["terminated"][0]) and bool(done[0])
    assert int(state.t) == 0
    assert not np.allclose(np.asarray(state.scene.obstacles.pos), obs0)


def _respawn_case(env, key, respawned, new_goal):
    state, _ = env.reset(key)
    mid = env._move(key, state, jnp.zeros((env.num_agents, 2))).replace(
        pos=state.pos, yaw=state.yaw, goal=state.goal, respawned=jnp.asarray(respawned),
        new_goal=jnp.asarray(new_goal), k_spawn=jax.random.fold_in(key, 7))
    par = env._respawn(mid, state.scene, sequential=False)
    seq = env._respawn(mid, state.scene, sequential=True)
    return state, par, seq


def test_vectorised_respawn_equals_sequential_for_one_agent(multi):
    env = multi[0]
    rng = np.random.default_rng(0)
    for trial in range(6):
        i = int(rng.integers(10))
        resp = np.zeros(10, bool)
        ng = np.zeros(10, bool)
        (resp if trial % 2 else ng)[i] = True
        state, par, seq = _respawn_case(env, jax.random.PRNGKey(trial), resp, ng)
        for k in ("pos", "yaw", "goal"):
            np.testing.assert_array_equal(np.asarray(getattr(par, k)), np.asarray(getattr(seq, k)))
        moved = np.any(np.asarray(par.goal) != np.asarray(state.goal), -1)
        assert moved[i] and moved.sum() == 1  # only the agent that needed a draw got one


def test_sequential_respawn_keeps_separation_for_many_agents(multi):
    env = multi[0]
    w = env.config.world
    for trial in range(4):
        resp = np.arange(10) % 2 == trial % 2  # five agents re-spawn at once
        state, _, seq = _respawn_case(env, jax.random.PRNGKey(10 + trial), resp, ~resp)
        pos, goal = np.asarray(seq.pos), np.asarray(seq.goal)
        dp = np.linalg.norm(pos[:, None] - pos[None], axis=-1) + 1e9 * np.eye(10)
        dg = np.linalg.norm(goal[:, None] - goal[None], axis=-1) + 1e9 * np.eye(10)
        assert dp.min() >= w.start_separation - 1e-5 and dg.min() >= w.start_separation - 1e-5
        assert np.all(np.linalg.norm(goal - pos, axis=-1) >= w.min_goal_distance - 1e-5)
        np.testing.assert_array_equal(pos[~resp], np.asarray(state.pos)[~resp])  # the others stay


def test_batch_step_equals_vmapped_step_core_with_respawns():
    """The batch path (re-spawn draws outside vmap, skipped when nobody needs one) gives exactly
    what vmap(step_core) gives, over steps with zero, one and several re-spawns per env."""
    env = NavEnv(preset("multi-10").override(robot={"dt": 1 / 15}, replay={"max_collisions": 0}))
    e = 4
    state, _ = env.batch_reset(jax.random.PRNGKey(0), e)

    def body(st, k):
        k1, k2 = jax.random.split(k)
        cmd = jnp.stack([jnp.ones((e, 10)), jax.random.uniform(k1, (e, 10), minval=-3, maxval=3)], -1)
        s1, _, r1, _, i1 = env.batch_step_command(k2, st, cmd)
        k_step = jax.random.split(k2)[0]
        s2, _, r2, _, _ = jax.vmap(env.step_core)(jax.random.split(k_step, e), st, cmd)
        err = jax.tree.reduce(jnp.maximum, jax.tree.map(
            lambda x, y: jnp.max(jnp.abs(x.astype(jnp.float32) - y.astype(jnp.float32))), (s1, r1), (s2, r2)))
        return s1, (err, jnp.max(jnp.sum(i1["respawned"], -1)))

    _, (err, most) = jax.jit(lambda st: jax.lax.scan(body, st, jax.random.split(jax.random.PRNGKey(1), 60)))(state)
    assert float(err.max()) == 0.0
    most = np.asarray(most)
    assert (most == 0).any() and (most == 1).any() and (most >= 2).any()


@pytest.mark.parametrize("stride", [1, 3])
def test_replay_ring_restores_exact_states_under_random_driving(stride):
    """Many restores (also of states just after other restores and re-spawns) with a short
    buffer: each restored state equals the recorded state of step t - count, frames included
    (the whole scan history when the stacked frames are ``stride`` steps apart)."""
    n = 7
    cfg = preset("single-30").override(world={"num_agents": 3}, robot={"dt": 1 / 15},
                                       replay={"buffer_len": n, "max_collisions": 5}, lidar={"frame_stride": stride})
    env = NavEnv(cfg)
    state, _ = env.reset(jax.random.PRNGKey(4))

    def body(st, k):
        k1, k2 = jax.random.split(k)
        cmd = jnp.stack([jnp.full((3,), 1.0), jax.random.uniform(k1, (3,), minval=-3, maxval=3)], -1)
        nxt, _, _, _, info = env.step_command(k2, st, cmd)
        rec = (nxt.pos, nxt.yaw, nxt.wheels, nxt.vel, nxt.frames, st.buffer.count, info["restored"], info["respawned"])
        return nxt, rec

    _, (pos, yaw, wheels, vel, frames, count, restored, respawned) = jax.jit(
        lambda s: jax.lax.scan(body, s, jax.random.split(jax.random.PRNGKey(5), 400)))(state)
    pos, yaw, wheels, vel, frames, count, restored, respawned = map(
        np.asarray, (pos, yaw, wheels, vel, frames, count, restored, respawned))
    hist = [(np.asarray(state.pos), np.asarray(state.yaw), np.asarray(state.wheels), np.asarray(state.vel),
             np.asarray(state.frames))]
    hist += [(pos[k], yaw[k], wheels[k], vel[k], frames[k]) for k in range(len(pos))]  # hist[t]: after step t
    checked = after_fresh = 0
    for k in range(len(pos)):
        t = k + 1
        for i in np.flatnonzero(restored[k]):
            s = t - count[k, i]
            assert 0 <= s < t and t - s <= n
            for got, want in zip(hist[t], hist[s]):
                np.testing.assert_array_equal(got[i], want[i])
            checked += 1
            after_fresh += bool(s > 0 and (restored[s - 1, i] or respawned[s - 1, i]))
    assert checked >= 10 and after_fresh >= 5, (checked, after_fresh)
    assert frames.shape[2] == 4 * stride + 1


def test_spaced_frame_stack_holds_the_scans_of_every_stride_th_step():
    """With ``lidar.frame_stride = k`` the observation is the scans of steps t - 4k, ..., t - k, t
    (oldest first; before step 4k the first scan stands in for the missing ones), built here from
    each step's newest scan alone."""
    k, steps = 4, 40
    cfg = preset("single-5").eval_mode().override(robot={"dt": 1 / 15}, lidar={"frame_stride": k},
                                                  episode={"max_steps": 200})
    env = NavEnv(cfg)
    state, obs0 = env.reset(jax.random.PRNGKey(2))
    chex.assert_shape(obs0.scans, (1, 5, 130))

    def body(st, key):
        k1, k2 = jax.random.split(key)
        cmd = jnp.stack([jnp.full((1,), 0.3), jax.random.uniform(k1, (1,), minval=-2, maxval=2)], -1)
        nxt, obs, _, _, info = env.step_command(k2, st, cmd)
        return nxt, (obs.scans, info["active"])

    _, (scans, active) = jax.jit(lambda s: jax.lax.scan(body, s, jax.random.split(jax.random.PRNGKey(3), steps)))(state)
    scans, active = np.asarray(scans)[:, 0], np.asarray(active)[:, 0]
    newest = np.concatenate([np.asarray(obs0.scans)[0, -1:], scans[:, -1]])  # newest[t]: the scan after step t
    assert newest.std(0).max() > 0.05  # the robot moved: the scans differ from step to step
    checked = 0
    for t in range(1, steps + 1):
        if not active[t - 1]:
            break
        want = newest[[max(0, t - j * k) for j in (4, 3, 2, 1, 0)]]
        np.testing.assert_array_equal(scans[t - 1], want)
        checked += 1
    assert checked >= 4 * k + 2, checked


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_is_a_zero_command(multi, bad):
    """A NaN / inf action entry brakes that agent (zero command), is counted in info, and
    leaves every other agent's step bit for bit what a finite action gives."""
    env, reset, step = multi
    state, _ = reset(jax.random.PRNGKey(0))
    a = jax.random.normal(jax.random.PRNGKey(1), (10, 2))
    ref = step(jax.random.PRNGKey(2), state, a)
    got = step(jax.random.PRNGKey(2), state, a.at[3, 1].set(bad))
    s1, _, r1, _, i1 = got
    assert np.isfinite(np.asarray(s1.pos)).all() and np.isfinite(np.asarray(r1)).all()
    assert np.asarray(i1["invalid_action"]).tolist() == [i == 3 for i in range(10)]
    np.testing.assert_array_equal(np.asarray(i1["cmd"])[3], [0.0, 0.0])
    others = np.arange(10) != 3
    np.testing.assert_array_equal(np.asarray(s1.pos)[others], np.asarray(ref[0].pos)[others])
    assert not np.asarray(ref[4]["invalid_action"]).any()
    # the batched path does the same
    sb, _, rb, _, ib = env.batch_step(jax.random.PRNGKey(2), jax.tree.map(lambda x: x[None], state),
                                      a.at[3, 1].set(bad)[None])
    assert np.isfinite(np.asarray(sb.pos)).all() and bool(ib["invalid_action"][0, 3])


def test_debug_step_names_the_first_non_finite_field(multi):
    env = multi[0]
    dstep = jax.jit(env.debug_step)
    state, _ = env.reset(jax.random.PRNGKey(0))
    err, _ = dstep(jax.random.PRNGKey(1), state, jnp.zeros((10, 2)))
    assert err.get() is None
    err, _ = dstep(jax.random.PRNGKey(1), state.replace(vel=state.vel.at[4, 0].set(jnp.nan)), jnp.zeros((10, 2)))
    assert "non-finite state.vel" in err.get()
    with pytest.raises(Exception, match="non-finite action"):
        dstep(jax.random.PRNGKey(1), state, jnp.full((10, 2), jnp.nan))[0].throw()


# ------------------------------------------------------------------------------------------
# what a collision hit (info["hit_*"])
# ------------------------------------------------------------------------------------------
def _drive_until_collision(cfg, scene, cmd, steps=300):
    """Constant physical commands (A, 2) in evaluation mode until every agent that will collide
    has; returns {agent: (step, info fields at its collision)}."""
    env = NavEnv(cfg, scene)
    step = jax.jit(env.step_command)
    state, _ = env.reset_to(jax.random.PRNGKey(0), scene)
    hits = {}
    for t in range(steps):
        state, _, _, _, info = step(jax.random.PRNGKey(t), state, jnp.asarray(cmd, jnp.float32))
        for i in np.nonzero(np.asarray(info["collided"]))[0]:
            hits[int(i)] = (t + 1, {k: np.asarray(v[i]) for k, v in info.items() if k.startswith("hit_")})
        no = ~np.asarray(info["collided"])
        assert (np.asarray(info["hit_kind"])[no] == 0).all() and (np.asarray(info["hit_index"])[no] == -1).all()
        if not bool(state.active.any()):
            break
    return hits


def test_hit_head_on_robots_report_each_other():
    """Two robots driven head-on at 0.5 m/s each: robot-robot, each other's index, relative speed
    (and closing speed) = the sum of their speeds, the contact dead ahead, the same step."""
    from lstp_jax.env import HIT_ROBOT
    cfg = preset("single-5").without_noise().override(world={"num_agents": 2}).eval_mode()
    scene = scene_from_dict({"arena": [8, 8], "obstacles": [],
                             "agents": [{"x": -1.0, "y": 0.5, "yaw": 0.0, "goal": [3.0, 0.5]},
                                        {"x": 1.0, "y": 0.5, "yaw": np.pi, "goal": [-3.0, 0.5]}]}, cfg)
    hits = _drive_until_collision(cfg, scene, [[0.5, 0.0], [0.5, 0.0]])
    assert set(hits) == {0, 1} and hits[0][0] == hits[1][0]
    for i, j in ((0, 1), (1, 0)):
        _, h = hits[i]
        assert int(h["hit_kind"]) == HIT_ROBOT and int(h["hit_index"]) == j
        assert float(h["hit_speed"]) == pytest.approx(1.0, abs=1e-4)
        assert float(h["hit_closing_speed"]) == pytest.approx(1.0, abs=1e-4)
        assert abs(float(h["hit_bearing"])) < 1e-3


def test_hit_from_the_side_and_on_an_obstacle():
    """A robot driven into the side of a standing one: bearing +90 deg for the one hit (left),
    0 for the driver, relative speed = the driver's; a robot driven into the second of three
    obstacles reports that obstacle's slot, its own speed, bearing 0; a wall is a wall."""
    from lstp_jax.env import HIT_OBSTACLE, HIT_ROBOT, HIT_WALL
    cfg = preset("single-5").without_noise().override(world={"num_agents": 3}).eval_mode()
    obstacles = [{"shape": "sphere", "x": -3.0, "y": -3.0}, {"shape": "cylinder", "x": 2.0, "y": -2.0},
                 {"shape": "cube", "x": 3.0, "y": 3.0}]
    agents = [{"x": 0.0, "y": 0.0, "yaw": 0.0, "goal": [-2.0, 1.5]},  # stands still
              {"x": 0.0, "y": 1.5, "yaw": -np.pi / 2, "goal": [0.0, -3.0]},  # drives into agent 0's left side
              {"x": 0.0, "y": -2.0, "yaw": 0.0, "goal": [3.5, -3.5]}]  # drives into the cylinder (slot 1)
    scene = scene_from_dict({"arena": [8, 8], "obstacles": obstacles, "agents": agents}, cfg)
    hits = _drive_until_collision(cfg, scene, [[0.0, 0.0], [0.6, 0.0], [0.8, 0.0]])
    assert set(hits) == {0, 1, 2}
    h0, h1, h2 = hits[0][1], hits[1][1], hits[2][1]
    assert int(h0["hit_kind"]) == int(h1["hit_kind"]) == HIT_ROBOT
    assert int(h0["hit_index"]) == 1 and int(h1["hit_index"]) == 0
    assert float(h0["hit_bearing"]) == pytest.approx(np.pi / 2, abs=1e-3)
    assert abs(float(h1["hit_bearing"])) < 1e-3
    assert float(h0["hit_speed"]) == pytest.approx(0.6, abs=1e-4) == float(h1["hit_speed"])
    assert int(h2["hit_kind"]) == HIT_OBSTACLE and int(h2["hit_index"]) == 1
    assert float(h2["hit_speed"]) == pytest.approx(0.8, abs=1e-4) and abs(float(h2["hit_bearing"])) < 1e-3
    # a boundary wall (the arena's walls follow the footprints: slots 3..6)
    wcfg = preset("single-5").without_noise().override(world={"num_agents": 1, "walls": True}).eval_mode()
    wscene = scene_from_dict({"arena": [8, 8], "obstacles": obstacles,
                              "agents": [{"x": 2.0, "y": 1.0, "yaw": 0.0, "goal": [-2.0, 1.0]}]}, wcfg)
    (step_w, hw), = _drive_until_collision(wcfg, wscene, [[1.0, 0.0]]).values()
    assert int(hw["hit_kind"]) == HIT_WALL and int(hw["hit_index"]) >= 3
    assert int(np.asarray(wscene.obstacles.shape)[int(hw["hit_index"])]) == 4


def test_hit_fields_do_not_change_the_step():
    """The hit fields are outputs only: a jitted step that returns them and one that drops them
    give bit-identical states, observations and dones on random driving with collisions
    (multi-10, eval mode). The reward is only close: XLA fuses it differently when outputs are
    dropped (1e-6 apart; the code before the hit fields did the same)."""
    cfg = preset("multi-10").override(episode={"max_steps": 200}).eval_mode()
    env = NavEnv(cfg)
    full = jax.jit(env.step)
    bare = jax.jit(lambda k, s, a: env.step(k, s, a)[:4])
    s1, _ = env.reset(jax.random.PRNGKey(5))
    s2 = s1
    any_hit = False
    for t in range(60):
        a = jax.random.uniform(jax.random.PRNGKey(100 + t), (cfg.world.num_agents, 2), minval=-1.0, maxval=1.0)
        s1, o1, r1, d1, info = full(jax.random.PRNGKey(t), s1, a)
        s2, o2, r2, d2 = bare(jax.random.PRNGKey(t), s2, a)
        any_hit |= bool(info["collided"].any())
        for x, y in zip(jax.tree.leaves((s1, o1, d1)), jax.tree.leaves((s2, o2, d2))):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        np.testing.assert_allclose(np.asarray(r1), np.asarray(r2), atol=1e-5)
    assert any_hit


def test_stall_clock_runs_while_stopped_and_restarts_on_progress_and_restore():
    """``Observation.stall``: dt per step while the robot makes no progress toward its goal, held
    at 0 while it closes in by lidar.stall_progress at a time, and 0 again after a restore."""
    cfg = preset("single-5").without_noise().override(replay={"buffer_len": 20})
    dt = cfg.robot.dt
    env = NavEnv(cfg, wall_scene(cfg, [{"x": 0.0, "y": 0.0, "yaw": 0.0, "goal": [3.5, 0.0]}]))
    step = jax.jit(env.step_command)
    state, obs = env.reset(jax.random.PRNGKey(0))
    assert float(obs.stall[0]) == 0.0
    stop = jnp.zeros((1, 2))
    for i in range(30):  # standing still: the clock counts every step
        state, obs, *_ = step(jax.random.PRNGKey(i), state, stop)
        assert float(obs.stall[0]) == pytest.approx((i + 1) * dt, rel=1e-6)
    # driving at the goal (through the cube's face): within stall_progress / (v dt) steps of every restart
    longest, restarts, restored = 0.0, 0, False
    for i in range(300):
        state, obs, r, done, info = step(jax.random.PRNGKey(100 + i), state, jnp.array([[0.5, 0.0]]))
        if bool(info["restored"][0]):
            restored = True
            assert float(obs.stall[0]) == 0.0  # a restore restarts the clock
            break
        restarts += float(obs.stall[0]) == 0.0
        if restarts:  # from the first restart on: 0.1 m at 0.5 m/s takes 0.2 s
            longest = max(longest, float(obs.stall[0]))
    assert restored, "the robot never reached the cube"
    assert restarts >= 5 and 0.2 - 2 * dt <= longest <= 0.2 + dt
    # eval mode: a finished agent's clock stops
    ecfg = cfg.eval_mode()
    eenv = NavEnv(ecfg, wall_scene(ecfg, [{"x": 0.0, "y": 0.0, "yaw": 0.0, "goal": [3.5, 0.0]}]))
    estep = jax.jit(eenv.step_command)
    s, o = eenv.reset(jax.random.PRNGKey(0))
    for i in range(300):
        s, o, r, done, info = estep(jax.random.PRNGKey(i), s, jnp.array([[0.5, 0.0]]))
        if not bool(s.active[0]):
            break
    frozen = float(o.stall[0])
    s, o, *_ = estep(jax.random.PRNGKey(999), s, jnp.array([[0.5, 0.0]]))
    assert float(o.stall[0]) == frozen


def test_static_robots_stand_still_for_the_scene_and_are_redrawn_with_it():
    """``episode.static_fraction`` (``--static-robots``): in training, a share of a scene's robots
    start inactive and stay put as static disks, with zero reward and no arrival or collision of their
    own, while the others drive; the next scene draws the share anew; evaluation ignores it."""
    cfg = preset("multi-10").override(episode={"max_steps": 40, "static_fraction": 0.4})
    env = NavEnv(cfg)
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    shares = [1.0 - float(reset(jax.random.PRNGKey(s))[0].active.mean()) for s in range(40)]
    assert 0.3 < np.mean(shares) < 0.5  # 400 Bernoulli(0.4) draws
    state, _ = reset(jax.random.PRNGKey(2))
    static = ~np.asarray(state.active)
    assert static.any() and (~static).any()
    pos0 = np.asarray(state.pos)
    act = jnp.tile(FORWARD, (10, 1))
    for i in range(39):
        state, obs, r, done, info = step(jax.random.PRNGKey(100 + i), state, act)
        np.testing.assert_array_equal(np.asarray(state.pos)[static], pos0[static])
        assert np.all(np.asarray(r)[static] == 0.0)
        assert not np.asarray(info["collided"])[static].any() and not np.asarray(info["arrived"])[static].any()
        np.testing.assert_array_equal(np.asarray(state.active), ~static)
    moved = np.linalg.norm(np.asarray(state.pos) - pos0, axis=-1)[~static]
    assert (moved > 0.3).mean() > 0.5  # the others drive (some collide and are restored)
    state, *_ = step(jax.random.PRNGKey(999), state, act)  # step 40: the scene is re-drawn
    assert int(state.t) == 0
    assert not np.array_equal(~np.asarray(state.active), static) or not np.allclose(state.pos, pos0)
    ev = NavEnv(cfg.eval_mode())
    assert all(bool(ev.reset(jax.random.PRNGKey(s))[0].active.all()) for s in range(5))
    with pytest.raises(ValueError, match="static_fraction"):
        preset("multi-10").override(episode={"static_fraction": 1.0})


def test_a_robot_standing_still_in_training_is_seen_and_hit_like_a_static_disk():
    """A training-mode robot made inactive (as ``episode.static_fraction`` makes some): the other
    robot's scan sees it ahead, drives into it as a robot hit (and is restored by the replay), while
    the standing one neither moves nor collides itself."""
    from lstp_jax.env import HIT_ROBOT
    cfg = preset("single-5").without_noise().override(world={"num_agents": 2}, episode={"max_steps": 200})
    scene = scene_from_dict({"arena": [8, 8], "obstacles": [],
                             "agents": [{"x": -1.0, "y": 0.5, "yaw": 0.0, "goal": [3.0, 0.5]},
                                        {"x": 0.5, "y": 0.5, "yaw": 0.0, "goal": [-3.0, 0.5]}]}, cfg)
    env = NavEnv(cfg, scene)
    step = jax.jit(env.step)
    state, obs = env.reset(jax.random.PRNGKey(0))
    state = state.replace(active=jnp.array([True, False]))
    ahead = np.asarray(obs.scans)[0, -1]  # agent 0's newest scan: the standing robot 1.5 m ahead
    beams = ahead.shape[-1]
    assert ahead[beams // 2 - 2: beams // 2 + 3].max() < 0.5 * ahead.max()
    act = jnp.concatenate([FORWARD, FORWARD])
    for i in range(150):  # 1.14 m to contact at up to 1 m/s, 60 Hz
        state, obs, r, done, info = step(jax.random.PRNGKey(i), state, act)
        np.testing.assert_allclose(state.pos[1], [0.5, 0.5], atol=1e-6)
        assert not bool(info["collided"][1]) and float(r[1]) == 0.0
        if bool(info["collided"][0]):
            assert int(info["hit_kind"][0]) == HIT_ROBOT and int(info["hit_index"][0]) == 1
            assert bool(info["restored"][0])
            break
    else:
        raise AssertionError("agent 0 never reached the standing robot")
