"""The geodesic goal term (lstp_jax.geodesic, ``reward.progress = "geodesic"``) against closed forms
(the straight line, the tangent-arc detour around a disk), a brute-force graph search on random
scenes, and its use in the environment: the shared per-step budget, the reward's telescoping sum,
``jax.vmap(env.step)`` against ``batch_step``, and nothing changed where it is off."""
import dataclasses
import heapq
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lstp_jax import geodesic as geo
from lstp_jax import scenario
from lstp_jax.config import preset
from lstp_jax.env import NavEnv
from lstp_jax.types import Obstacles

CFG = preset("single-30")
GRID = geo.grid_of(CFG)  # 0.1 m cells over the 8 x 8 m arena plus 1 m
FIELD = jax.jit(geo.goal_field, static_argnums=2)


def spheres(centres, radius=0.5):
    c = np.asarray(centres, np.float32).reshape(-1, 2)
    m = len(c)
    return Obstacles(shape=jnp.zeros(m, jnp.int32), pos=jnp.asarray(c), yaw=jnp.zeros(m),
                     half=jnp.zeros((m, 2)), radius=jnp.full(m, radius), valid=jnp.ones(m, bool))


def with_reward(cfg, **kw):
    return dataclasses.replace(cfg, reward=dataclasses.replace(cfg.reward, **kw))


def test_grid_covers_the_arena_and_its_margin():
    assert GRID.res == 0.1 and GRID.shape == (100, 100) and GRID.grow == pytest.approx(0.19)
    xs, ys = geo.cell_centres(GRID)
    assert xs[0] == pytest.approx(-4.95) and xs[-1] == pytest.approx(4.95) and ys[0] == pytest.approx(-4.95)


def test_empty_world_gives_the_straight_distance_and_the_goal_direction():
    rng = np.random.default_rng(0)
    goal = jnp.asarray(rng.uniform(-3, 3, 2), jnp.float32)
    f = FIELD(spheres([[100.0, 100.0]]), goal, GRID)  # the one disk lies far outside the grid
    pts = rng.uniform(-4, 4, (1000, 2)).astype(np.float32)
    v, ok = geo.lookup(f, jnp.asarray(pts), GRID)
    e = np.linalg.norm(pts - np.asarray(goal), axis=1)
    assert np.all(np.asarray(ok))
    # first-order eikonal: long by at most ~2 % plus a cell along the diagonals, never short
    assert np.all(np.asarray(v) >= e - 0.02) and np.all(np.asarray(v) <= 1.02 * e + 0.1)
    yaw = rng.uniform(-np.pi, np.pi, 1000).astype(np.float32)
    m, ok = geo.measure(f, jnp.asarray(pts), jnp.asarray(yaw), GRID)
    psi = np.sqrt(np.maximum(np.asarray(m) ** 2 - np.asarray(v) ** 2, 0.0))
    bearing = np.arctan2(np.asarray(goal)[1] - pts[:, 1], np.asarray(goal)[0] - pts[:, 0]) - yaw
    true = np.abs(np.arctan2(np.sin(bearing), np.cos(bearing)))
    far = np.asarray(ok) & (e > 0.5)
    err = np.degrees(np.abs(psi[far] - true[far]))
    assert far.mean() > 0.95 and np.max(err) < 12.0 and np.median(err) < 4.0


def test_detour_around_one_disk_matches_the_tangent_arc_length():
    # start and goal at distance d on either side of a disk of grown radius R: two tangents and an
    # arc, 2 sqrt(d^2 - R^2) + R (pi - 2 acos(R / d))
    d, r = 2.5, 0.5
    R = r + GRID.grow
    exact = 2 * math.sqrt(d * d - R * R) + R * (math.pi - 2 * math.acos(R / d))
    f = FIELD(spheres([[0.0, 0.0]], r), jnp.array([d, 0.0]), GRID)
    v, ok = geo.lookup(f, jnp.array([-d, 0.0]), GRID)
    assert bool(ok) and exact - 0.05 <= float(v) <= 1.03 * exact + 0.1
    assert float(v) > 2 * d + 0.1  # it did go around
    # off the symmetry line in front of the disk, facing the goal, the way leads round the disk's
    # near side: the tangent from (-1.2, 0.2) leaves 28 degrees to the left of the goal's bearing
    p = jnp.array([[-1.2, 0.2]])
    yaw = jnp.arctan2(0.0 - p[:, 1], d - p[:, 0])
    m, ok = geo.measure(f[None], p, yaw, GRID)
    psi = math.sqrt(max(float(m[0]) ** 2 - float(geo.lookup(f, p[0], GRID)[0]) ** 2, 0.0))
    tangent = -math.atan2(0.2, 1.2) + math.asin(R / math.hypot(1.2, 0.2)) + math.atan2(0.2, d + 1.2)
    assert bool(ok[0]) and abs(psi - tangent) < math.radians(8)


def _grid_search(free: np.ndarray, seeds: dict, res: float) -> np.ndarray:
    """Dijkstra over the free cells, 4-neighbour steps of ``res``, from ``seeds`` {(r, c): d0}."""
    ny, nx = free.shape
    dist = np.full(free.shape, np.inf)
    heap = [(d0, rc) for rc, d0 in seeds.items()]
    for d0, rc in heap:
        dist[rc] = d0
    heapq.heapify(heap)
    while heap:
        d, (r, c) = heapq.heappop(heap)
        if d > dist[r, c]:
            continue
        for rr, cc in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
            if 0 <= rr < ny and 0 <= cc < nx and free[rr, cc] and d + res < dist[rr, cc]:
                dist[rr, cc] = d + res
                heapq.heappush(heap, (d + res, (rr, cc)))
    return dist


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_random_scene_field_lies_between_the_straight_line_and_a_grid_search(seed):
    """On spec scenes: the same cells reachable as a brute-force 4-neighbour search from the same
    seeds, and every value between the straight distance and that search's (Manhattan-step) length."""
    sc = scenario.sample_scene(jax.random.PRNGKey(seed), CFG)
    goal = np.asarray(sc.goal[0])
    f = np.asarray(FIELD(sc.obstacles, sc.goal[0], GRID))
    free = np.asarray(geo.free_cells(sc.obstacles, GRID))
    xs, ys = geo.cell_centres(GRID)
    col, row = int((goal[0] - GRID.x0) // GRID.res), int((goal[1] - GRID.y0) // GRID.res)
    seeds = {(r, c): float(np.hypot(xs[c] - goal[0], ys[r] - goal[1]))
             for r in (row - 1, row, row + 1) for c in (col - 1, col, col + 1) if free[r, c]}
    ref = _grid_search(free, seeds, GRID.res)
    reach = np.isfinite(ref)
    np.testing.assert_array_equal(f < geo.UNREACHABLE / 2, reach)
    straight = np.hypot(xs[None, :] - goal[0], ys[:, None] - goal[1])
    assert np.all(f[reach] >= straight[reach] - 0.02) and np.all(f[reach] <= ref[reach] + 1e-4)
    assert reach.mean() > 0.4 and np.all(f[~free] == geo.UNREACHABLE)


def test_refresh_spends_the_budget_on_the_longest_waiting_and_is_shared_by_a_batch():
    keys = jax.random.split(jax.random.PRNGKey(5), 6)
    scenes = jax.vmap(lambda k: scenario.sample_scene(k, CFG))(keys)
    goals = scenes.goal  # (6, 1, 2)
    field = jnp.zeros((6, 1) + GRID.shape, jnp.float32)
    fgoal = jnp.full((6, 1, 2), geo.NO_GOAL, jnp.float32)
    wait = jnp.zeros((6, 1), jnp.int32)
    step = jax.jit(jax.vmap(lambda o, q, f, fg, w: geo.refresh(o, q, f, fg, w, 2, GRID)))
    f1, fg1, w1 = step(scenes.obstacles, goals, field, fgoal, wait)
    done = np.all(np.asarray(fg1) == np.asarray(goals), axis=-1)[:, 0]
    np.testing.assert_array_equal(done, [True, True, False, False, False, False])  # 2 for the batch
    np.testing.assert_array_equal(np.asarray(w1)[:, 0], [0, 0, 1, 1, 1, 1])
    for e in (0, 1):
        np.testing.assert_allclose(f1[e, 0], FIELD(jax.tree.map(lambda x: x[e], scenes.obstacles), goals[e, 0], GRID))
    f2, fg2, w2 = step(scenes.obstacles, goals, f1, fg1, w1)
    f3, fg3, w3 = step(scenes.obstacles, goals, f2, fg2, w2)
    assert np.all(np.asarray(fg3) == np.asarray(goals)) and np.all(np.asarray(w3) == 0)
    np.testing.assert_array_equal(np.asarray(f3[:2]), np.asarray(f1[:2]))  # computed once, then kept
    # a new goal for environments 4 and 1: those two, next call; the others untouched
    goals2 = goals.at[4, 0].set(goals[4, 0] + 0.3).at[1, 0].set(goals[0, 0])
    f4, fg4, _ = step(scenes.obstacles, goals2, f3, fg3, w3)
    np.testing.assert_array_equal(np.asarray(fg4), np.asarray(goals2))
    keep = np.array([0, 2, 3, 5])
    np.testing.assert_array_equal(np.asarray(f4)[keep], np.asarray(f3)[keep])
    # one environment of three agents, unbatched: the budget is that environment's
    obs0 = jax.tree.map(lambda x: x[0], scenes.obstacles)
    g3 = jnp.stack([goals[0, 0], goals[1, 0], goals[2, 0]])
    out = jax.jit(lambda: geo.refresh(obs0, g3, jnp.zeros((3,) + GRID.shape), jnp.full((3, 2), geo.NO_GOAL),
                                      jnp.zeros(3, jnp.int32), 2, GRID))()
    np.testing.assert_array_equal(np.all(np.asarray(out[1]) == np.asarray(g3), -1), [True, True, False])


@pytest.fixture(scope="module")
def geo_env():
    cfg = with_reward(CFG, progress="geodesic", hs_coef=0.0, proximity_coef=0.0)
    return NavEnv(cfg)


def _drive(env, state, steps, v=0.6, w=0.4, seed=0):
    act = jnp.zeros(state.pos.shape[:-2] + (env.num_agents, 2)).at[..., 0].set(v).at[..., 1].set(w)

    def body(st, k):
        st2, obs, r, done, info = (env.batch_step if st.pos.ndim == 3 else env.step)(k, st, act)
        return st2, (st, r, info["arrived"] | info["collided"] | info["truncated"])
    return jax.lax.scan(body, state, jax.random.split(jax.random.PRNGKey(seed), steps))


def test_env_goal_term_telescopes_on_the_geodesic_measure(geo_env):
    """With the obstacle terms zeroed, the rewards of an episode's steps sum to w_goal times the fall
    of the geodesic measure from its first to its last pose once the field is there, and equal the
    spec's measure's rewards on the first step, before any field."""
    env = geo_env
    for seed in range(11, 31):  # the first scene whose start the goal's field reaches (no closed pocket)
        state, _ = env.reset(jax.random.PRNGKey(seed))
        f = FIELD(state.scene.obstacles, state.goal[0], GRID)
        if bool(geo.measure(f[None], state.pos, state.yaw, GRID)[1][0]):
            break
    assert state.geo_field.shape == (1,) + GRID.shape and bool(jnp.all(state.geo_goal == geo.NO_GOAL))
    final, (states, r, ended) = jax.jit(lambda s: _drive(env, s, 12))(state)
    assert not bool(jnp.any(ended)), "the test's drive must not end the episode"
    assert bool(jnp.all(states.geo_goal[1:] == states.goal[1:]))  # the field arrives after step 0
    spec = NavEnv(with_reward(CFG, hs_coef=0.0, proximity_coef=0.0))
    _, (_, r_spec, _) = jax.jit(lambda s: _drive(spec, s, 12))(state.replace(geo_field=jnp.zeros((1, 1, 1))))
    assert float(r[0, 0]) == pytest.approx(float(r_spec[0, 0]), abs=1e-6)
    m = lambda st: geo.measure(st.geo_field, st.pos, st.yaw, GRID)  # noqa: E731
    m1, ok1 = m(jax.tree.map(lambda x: x[1], states))
    mN, okN = m(final)
    assert bool(ok1[0]) and bool(okN[0])
    total = float(jnp.sum(r[1:, 0]))
    assert total == pytest.approx(env.config.reward.w_goal * float(m1[0] - mN[0]), abs=1e-4)
    assert abs(total - float(jnp.sum(r_spec[1:, 0]))) > 1e-3  # a different measure than the spec's


def test_vmap_step_equals_batch_step_with_the_geodesic_term(geo_env):
    env = geo_env
    state, _ = env.batch_reset(jax.random.PRNGKey(3), 4)
    act = jnp.zeros((4, 1, 2)).at[..., 0].set(0.7)
    keys = jax.random.split(jax.random.PRNGKey(9), 3)

    def run(step):
        st, rs = state, []
        for k in keys:
            st, _, r, _, _ = step(k, st, act)
            rs.append(r)
        return st, jnp.stack(rs)
    s_b, r_b = run(jax.jit(env.batch_step))
    vm = jax.jit(lambda k, s, a: jax.vmap(env.step)(jax.random.split(k, 4), s, a))
    s_v, r_v = run(vm)
    # the same budget (2 fields per batched step) in both: after 3 steps, 4 agents have their fields
    assert int(jnp.sum(jnp.all(s_b.geo_goal == s_b.goal, -1))) == 4
    assert int(jnp.sum(jnp.all(s_v.geo_goal == s_v.goal, -1))) == 4
    np.testing.assert_allclose(np.asarray(s_b.geo_field), np.asarray(s_v.geo_field), atol=1e-5)
    assert np.all(np.isfinite(np.asarray(r_b))) and np.all(np.isfinite(np.asarray(r_v)))


def test_off_by_default_and_in_evaluation():
    """The spec's measure keeps no fields; an evaluation environment never computes one."""
    state, _ = NavEnv(CFG).reset(jax.random.PRNGKey(0))
    assert state.geo_field.shape == (1, 1, 1) and not NavEnv(CFG).geodesic_on
    ev = dataclasses.replace(with_reward(CFG, progress="geodesic"),
                             episode=dataclasses.replace(CFG.episode, mode="eval"))
    assert not NavEnv(ev).geodesic_on and NavEnv(ev).reset(jax.random.PRNGKey(0))[0].geo_field.shape == (1, 1, 1)


@pytest.mark.parametrize("field, value", [("geodesic_res", 0.0), ("geodesic_res", float("nan")),
                                          ("geodesic_margin", -1.0), ("geodesic_budget", 0), ("progress", "maze")])
def test_bad_geodesic_config_is_refused_naming_the_field(field, value):
    with pytest.raises(ValueError, match=f"reward.{field}"):
        with_reward(CFG, **{field: value}).validate()
