"""Scene sampling constraints (checked against a numpy reference) and JSON files."""
import json

import jax
import numpy as np
import pytest

from lstp_jax.config import preset
from lstp_jax.scenario import (ScenarioError, load_scenario, load_scene, sample_scene, sample_scene_checked,
                               save_scene, scene_to_dict)


def np_sdf(p, shape_half, radius, c, yaw):
    """Independent numpy distance to a footprint (rounded rectangle)."""
    d = p - c
    q = np.array([np.cos(yaw) * d[0] + np.sin(yaw) * d[1], -np.sin(yaw) * d[0] + np.cos(yaw) * d[1]])
    q = np.abs(q) - shape_half
    return np.linalg.norm(np.maximum(q, 0)) + min(max(q[0], q[1]), 0) - radius


@pytest.mark.parametrize("name", ["single-30", "multi-10"])
def test_sampled_scenes_honour_spec(name):
    cfg = preset(name)
    scenes = jax.jit(jax.vmap(lambda k: sample_scene(k, cfg)))(jax.random.split(jax.random.PRNGKey(0), 16))
    scenes = jax.tree.map(np.asarray, scenes)
    w = cfg.world
    assert scenes.ok.all()
    for s in range(16):
        o = jax.tree.map(lambda a: a[s], scenes.obstacles)
        assert o.valid.sum() == w.num_obstacles
        assert ((o.yaw >= 0) & (o.yaw < np.pi)).all()
        assert (np.abs(o.pos) <= np.array(w.arena) / 2).all()
        pts = np.concatenate([scenes.start_pos[s], scenes.goal[s]])
        for p in pts:
            dmin = min(np_sdf(p, o.half[m], o.radius[m], o.pos[m], o.yaw[m]) for m in range(len(o.yaw)) if o.valid[m])
            assert dmin >= w.start_clearance - 1e-4
            assert (np.abs(p) <= np.array(w.arena) / 2).all()
        for arr in (scenes.start_pos[s], scenes.goal[s]):
            dd = np.linalg.norm(arr[:, None] - arr[None], axis=-1) + np.eye(len(arr)) * 99
            assert dd.min() >= w.start_separation - 1e-5
        assert (np.linalg.norm(scenes.start_pos[s] - scenes.goal[s], axis=-1) >= w.min_goal_distance - 1e-5).all()


@pytest.mark.parametrize("name", ["orig-single-30", "orig-multi-10"])
def test_circle_layout_of_the_original_code(name):
    """Layout "circle": N starts evenly on the circle, facing the centre, goals antipodal;
    obstacles uniform in the 20 x 20 m arena (the original code's test worlds)."""
    cfg = preset(name)
    w = cfg.world
    scenes = jax.tree.map(np.asarray, jax.jit(jax.vmap(lambda k: sample_scene(k, cfg)))(
        jax.random.split(jax.random.PRNGKey(2), 8)))
    assert scenes.ok.all()
    n = w.num_agents
    for s in range(8):
        st, g, yaw = scenes.start_pos[s], scenes.goal[s], scenes.start_yaw[s]
        np.testing.assert_allclose(np.linalg.norm(st, axis=-1), w.circle_radius, rtol=1e-5)
        np.testing.assert_allclose(g, -st, atol=1e-4)
        ang = np.sort(np.mod(np.arctan2(st[:, 1], st[:, 0]), 2 * np.pi))
        np.testing.assert_allclose(np.diff(np.append(ang, ang[0] + 2 * np.pi)), 2 * np.pi / n, atol=1e-4)
        heading = np.stack([np.cos(yaw), np.sin(yaw)], -1)
        np.testing.assert_allclose(heading, -st / w.circle_radius, atol=1e-5)  # facing the centre
        o = jax.tree.map(lambda a: a[s], scenes.obstacles)
        assert o.valid.sum() == w.num_obstacles and (np.abs(o.pos[o.valid]) <= 10.0).all()
    # all 8 scenes put the obstacles in different places, the agents in the same
    assert np.unique(np.round(scenes.obstacles.pos[:, 0, 0], 4)).size == 8
    # an obstacle on a start is reported
    small = preset(name).override(world={"circle_radius": 1.0, "arena": (4.0, 4.0), "num_obstacles": 60})
    oks = jax.vmap(lambda k: sample_scene(k, small).ok)(jax.random.split(jax.random.PRNGKey(0), 8))
    assert not np.asarray(oks).all()


def test_shapes_are_uniform():
    cfg = preset("single-30")
    scenes = jax.jit(jax.vmap(lambda k: sample_scene(k, cfg)))(jax.random.split(jax.random.PRNGKey(1), 64))
    counts = np.bincount(np.asarray(scenes.obstacles.shape).ravel(), minlength=4)
    assert counts.sum() == 64 * 30
    assert (np.abs(counts / counts.sum() - 0.25) < 0.04).all()


def test_impossible_scene_is_reported():
    cfg = preset("single-5").override(world={"arena": (3.0, 3.0), "num_agents": 2, "min_goal_distance": 3.9,
                                             "pool_size": 64, "candidates": 64})
    assert not bool(sample_scene(jax.random.PRNGKey(0), cfg).ok)
    with pytest.raises(ScenarioError, match="could not place"):
        sample_scene_checked(jax.random.PRNGKey(0), cfg)


def test_json_round_trip(tmp_path):
    cfg = preset("multi-10")
    scene = sample_scene_checked(jax.random.PRNGKey(3), cfg)
    path = save_scene(scene, tmp_path / "s.json", cfg)
    back = load_scene(path, cfg)
    np.testing.assert_allclose(back.start_pos, scene.start_pos, atol=1e-6)
    np.testing.assert_allclose(back.goal, scene.goal, atol=1e-6)
    np.testing.assert_array_equal(back.obstacles.shape, scene.obstacles.shape)
    np.testing.assert_allclose(back.obstacles.half, scene.obstacles.half)
    assert scene_to_dict(back, cfg) == json.loads(path.read_text())


GOOD = {"arena": [8, 8], "obstacles": [{"shape": "cube", "x": 2.0, "y": 0.0, "yaw": 0.3}],
        "agents": [{"x": 0.0, "y": 0.0, "yaw": 0.0, "goal": [3.5, 2.0], "name": "extra fields are fine"}]}


@pytest.mark.parametrize("mutate,msg", [
    (lambda d: d.pop("agents"), "missing key 'agents'"),
    (lambda d: d["obstacles"][0].pop("x"), r"obstacles\[0\]: missing key 'x'"),
    (lambda d: d["obstacles"][0].update(shape="pyramid"), r"obstacles\[0\]: unknown shape 'pyramid'"),
    (lambda d: d["agents"][0].update(x=2.0), r"agents\[0\] starts inside an obstacle"),
    (lambda d: d["agents"][0].update(goal=[1.0]), r"agents\[0\]: 'goal' must be"),
    (lambda d: d["agents"][0].update(y="zero"), r"agents\[0\]\.y = \"zero\" is not a finite number"),
    # issue 16: nothing that makes an obstacle invisible or a robot unreachable is accepted
    (lambda d: d["obstacles"][0].update(yaw=float("nan")), r"obstacles\[0\]\.yaw = NaN is not a finite number"),
    (lambda d: d["obstacles"][0].update(yaw="0.3"), r"obstacles\[0\]\.yaw = \"0.3\" is not a finite number"),
    (lambda d: d["obstacles"][0].update(x=True), r"obstacles\[0\]\.x = true is not a finite number"),
    (lambda d: d["agents"][0].update(yaw=float("-inf")), r"agents\[0\]\.yaw = -Infinity is not a finite number"),
    (lambda d: d["agents"][0].update(goal=[float("nan"), 1.0]), r"agents\[0\]\.goal\[0\] = NaN is not a finite"),
    (lambda d: d.update(arena=[float("inf"), 8]), r"arena\[0\] = Infinity is not a finite number"),
    (lambda d: d.update(arena=[0, 8]), r"arena\[0\] = 0 must be > 0"),
    (lambda d: d.update(arena="8x8"), r"arena = \"8x8\" must be \[width, height\]"),
    (lambda d: d["agents"][0].update(x=-4.5), r"agents\[0\]\.x = -4.5 is outside the arena \[-4, 4\]"),
    (lambda d: d["agents"][0].update(goal=[3.5, 7.0]), r"agents\[0\]\.goal\[1\] = 7 is outside the arena"),
    (lambda d: d["agents"][0].update(goal=[2.1, 0.1]), r"agents\[0\] has its goal inside an obstacle"),
])
def test_malformed_files_name_file_and_entry(tmp_path, mutate, msg):
    cfg = preset("single-5")
    d = json.loads(json.dumps(GOOD))
    mutate(d)
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(d))
    with pytest.raises(ScenarioError, match=msg) as e:
        load_scene(p, cfg)
    assert "bad.json" in str(e.value)


def test_missing_and_invalid_json(tmp_path):
    cfg = preset("single-5")
    with pytest.raises(ScenarioError, match="does not exist"):
        load_scene(tmp_path / "nope.json", cfg)
    p = tmp_path / "broken.json"
    p.write_text("{not json")
    with pytest.raises(ScenarioError, match="not valid JSON"):
        load_scene(p, cfg)
    p.write_text(json.dumps(GOOD))
    assert load_scene(p, cfg).start_pos.shape == (1, 2)


def test_scenario_world_is_the_files(tmp_path):
    """load_scenario / NavEnv.from_scenario take the file's arena and agent count: 60 robots in
    20 x 20 m do not fit the preset's 8 x 8 m packing bound, and need not (issue 16)."""
    from lstp_jax.env import NavEnv
    cfg = preset("single-30")
    agents = [{"x": -9.0 + 1.5 * i, "y": -9.0 + 3.0 * j, "goal": [9.0 - 1.5 * i, -9.0 + 3.0 * j + 1.5]}
              for i in range(12) for j in range(5)]
    p = tmp_path / "many.json"
    p.write_text(json.dumps({"arena": [20, 20], "obstacles": [], "agents": agents}))
    scene, c = load_scenario(p, cfg)
    assert c.world.arena == (20.0, 20.0) and c.world.num_agents == 60 and scene.start_pos.shape == (60, 2)
    env = NavEnv.from_scenario(p, cfg)
    assert env.config == c
    NavEnv(env.config)  # what the evaluator builds from it: validates
    # a file whose robots overflow its own arena's packing bound is refused naming the file
    p.write_text(json.dumps({"arena": [3, 3], "obstacles": [],
                             "agents": [{"x": -1.2 + 0.4 * i, "y": -1.2 + 0.4 * j, "goal": [0.0, 0.0]}
                                        for i in range(7) for j in range(7)]}))
    with pytest.raises(ScenarioError, match=r"many.json: .*world.num_agents"):
        load_scenario(p, cfg)


def test_circle_layout_scene_round_trips(tmp_path):
    """A saved circle-layout scene (robots outside the obstacles' square) loads back: its
    arena is widened to hold the starts and goals."""
    cfg = preset("orig-multi-10")
    scene = sample_scene_checked(jax.random.PRNGKey(1), cfg)
    path = save_scene(scene, tmp_path / "c.json", cfg)
    arena = json.loads(path.read_text())["arena"]
    assert max(arena) >= 2 * 17.0 - 1e-3 and min(arena) > 20.0
    back, c = load_scenario(path, cfg)
    np.testing.assert_allclose(back.start_pos, scene.start_pos, atol=1e-6)


@pytest.mark.parametrize("name", ["multi-10-swap", "multi-10-swap-r8"])
def test_mixed_layout_swaps_a_share_and_clears_their_points(name):
    """Layout "mixed" (the multi-10-swap training stages): about ``circle_fraction`` of the scenes
    are circle swaps whose starts and goals have ``start_clearance`` from every remaining obstacle
    (checked with the numpy distance); the other scenes are exactly the random layout's. On the 4 m
    circle some obstacles are cleared; on the 8 m one (outside the field) none are."""
    cfg = preset(name)
    w = cfg.world
    rnd = cfg.override(world={"layout": "random"})
    keys = jax.random.split(jax.random.PRNGKey(5), 64)
    mixed = jax.tree.map(np.asarray, jax.jit(jax.vmap(lambda k: sample_scene(k, cfg)))(keys))
    plain = jax.tree.map(np.asarray, jax.jit(jax.vmap(lambda k: sample_scene(k, rnd)))(keys))
    on_circle = np.all(np.abs(np.linalg.norm(mixed.start_pos, axis=-1) - w.circle_radius) < 1e-4, axis=-1)
    assert 0.3 <= on_circle.mean() <= 0.7  # 64 Bernoulli(0.5) draws
    assert mixed.ok.all()
    for s in range(64):
        o = jax.tree.map(lambda a: a[s], mixed.obstacles)
        if on_circle[s]:
            np.testing.assert_allclose(mixed.goal[s], -mixed.start_pos[s], atol=1e-4)
            if w.circle_radius < min(w.arena) / 2:
                assert 0 < o.valid.sum() < w.num_obstacles  # some cleared, most kept
            else:  # the circle lies outside the field: its points are clear already
                assert o.valid.sum() == w.num_obstacles
            assert (o.valid <= plain.obstacles.valid[s]).all()
            for p in np.concatenate([mixed.start_pos[s], mixed.goal[s]]):
                for m in np.flatnonzero(o.valid):
                    assert np_sdf(p, o.half[m], o.radius[m], o.pos[m], o.yaw[m]) >= w.start_clearance - 1e-4
        else:
            for a, b in zip(jax.tree.leaves(jax.tree.map(lambda a: a[s], mixed)),
                            jax.tree.leaves(jax.tree.map(lambda a: a[s], plain))):
                np.testing.assert_array_equal(a, b)
