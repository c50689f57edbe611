"""The PyBullet validator (pybullet_check): scene and scan parity, motion, freezing, the commands."""
from __future__ import annotations

import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pb = pytest.importorskip("pybullet")

from lstp_jax import sensor  # noqa: E402
from lstp_jax.config import SHAPES, preset  # noqa: E402
from lstp_jax.geometry import ray_obstacles  # noqa: E402
from lstp_jax.scenario import sample_scene, scene_from_dict  # noqa: E402
from pybullet_check import fidelity, rollout  # noqa: E402
from pybullet_check.robot import RobotParams  # noqa: E402
from pybullet_check.world import BulletWorld, SceneArrays  # noqa: E402

CFG10 = preset("multi-10").without_noise()


@jax.jit
def _sur_scan(pos, yaw, obstacles):
    return sensor.scan(jax.random.PRNGKey(0), pos, yaw, obstacles, CFG10.lidar, CFG10.robot.radius)


def _separated_poses(scene, rng, n, sep=0.5):
    pool = np.asarray(scene.pool)[np.asarray(scene.pool_valid)]
    out = []
    for i in rng.permutation(len(pool)):
        if all(np.linalg.norm(pool[i] - q) >= sep for q in out):
            out.append(pool[i])
        if len(out) == n:
            break
    assert len(out) == n
    return np.asarray(out), rng.uniform(-math.pi, math.pi, n)


@pytest.fixture(scope="module")
def scene10():
    return sample_scene(jax.random.PRNGKey(3), CFG10)


@pytest.fixture(scope="module")
def world10(scene10):
    w = BulletWorld(scene10, CFG10)
    yield w
    w.close()


# ------------------------------------------------------------------------------------------
# scene parity
# ------------------------------------------------------------------------------------------
def test_scene_parity_bodies_poses_and_aabbs(scene10, world10):
    w, s = world10, SceneArrays.from_scene(scene10)
    assert len(w.obstacle_ids) == int(np.asarray(scene10.obstacles.valid).sum()) == len(s.shape)
    zl = RobotParams().lidar_height
    for k, b in enumerate(w.obstacle_ids):
        lo, hi = pb.getAABB(b, physicsClientId=w.cid)
        c, sn = abs(math.cos(s.yaw[k])), abs(math.sin(s.yaw[k]))
        hx, hy = s.half[k]
        r = s.radius[k]
        ext = np.array([c * hx + sn * hy + r, sn * hx + c * hy + r])  # footprint's world AABB half-size
        over_hi = np.array(hi[:2]) - s.pos[k] - ext
        over_lo = s.pos[k] - np.array(lo[:2]) - ext
        assert (over_hi > -1e-4).all() and (over_lo > -1e-4).all(), (SHAPES[s.shape[k]], over_hi, over_lo)
        if SHAPES[s.shape[k]] in ("sphere", "cube"):  # exact AABBs
            np.testing.assert_allclose(over_hi, 0, atol=1e-4)
            np.testing.assert_allclose(over_lo, 0, atol=1e-4)
        assert lo[2] < zl < hi[2]  # the scan plane cuts every obstacle
        (_, _, z), _ = pb.getBasePositionAndOrientation(b, physicsClientId=w.cid)
        if SHAPES[s.shape[k]] in ("sphere", "capsule"):  # widest section in the scan plane
            assert abs(z - zl) < 1e-9
        else:
            assert abs(lo[2]) < 2e-3  # standing on the ground
    pos, yaw = w.poses()
    np.testing.assert_allclose(pos, np.asarray(scene10.start_pos), atol=1e-5)
    np.testing.assert_allclose(np.angle(np.exp(1j * (yaw - np.asarray(scene10.start_yaw)))), 0, atol=1e-5)
    np.testing.assert_allclose(w.heights(), RobotParams().wheel_radius, atol=1e-3)


@jax.jit
def _ray_ref(origins, dirs, obstacles):
    return jax.vmap(lambda o, u: ray_obstacles(o, u[None], obstacles)[0])(origins, dirs)


@pytest.mark.parametrize("shape", SHAPES)
def test_footprint_by_rays(shape):
    """Rays from a ring around one obstacle hit its 2D footprint where lstp_jax says (< 2 mm)."""
    yaw = 0.7
    d = {"obstacles": [{"shape": shape, "x": 0.0, "y": 0.0, "yaw": yaw}], "agents": [{"x": 3.0, "y": 3.0, "goal": [-3, -3]}]}
    scene = scene_from_dict(d, CFG10)
    w = BulletWorld(scene, CFG10, settle_steps=0)
    try:
        ang = np.linspace(0, 2 * np.pi, 72, endpoint=False)
        origin = 2.5 * np.stack([np.cos(ang), np.sin(ang)], -1)
        dirs = -np.stack([np.cos(ang + 0.05), np.sin(ang + 0.05)], -1)
        zl = RobotParams().lidar_height
        p0 = np.concatenate([origin, np.full((72, 1), zl)], 1)
        p1 = np.concatenate([origin + 5.0 * dirs, np.full((72, 1), zl)], 1)
        res = pb.rayTestBatch(p0.tolist(), p1.tolist(), physicsClientId=w.cid)
        t_pb = np.array([r[2] * 5.0 if r[0] >= 0 else np.inf for r in res])
        t_ref = np.asarray(_ray_ref(jnp.asarray(origin, jnp.float32), jnp.asarray(dirs, jnp.float32), scene.obstacles))
        assert np.isfinite(t_pb).all()
        np.testing.assert_allclose(t_pb, t_ref, atol=2e-3)
    finally:
        w.close()


# ------------------------------------------------------------------------------------------
# scan parity
# ------------------------------------------------------------------------------------------
def test_scan_parity_random_poses(scene10, world10):
    rng = np.random.default_rng(0)
    errs = []
    for _ in range(3):
        pos, yaw = _separated_poses(scene10, rng, 10)
        world10.place(pos, yaw)
        zb = world10.scan()
        zs = np.asarray(_sur_scan(jnp.asarray(pos, jnp.float32), jnp.asarray(yaw, jnp.float32), scene10.obstacles))
        errs.append(np.abs(zb - zs).ravel())
    e = np.concatenate(errs)
    assert (e <= 0.01).mean() >= 0.99, (e <= 0.01).mean()
    assert np.median(e) < 1e-3


def test_robots_see_each_other_not_themselves():
    d = {"obstacles": [], "agents": [{"x": 0.0, "y": 0.0, "yaw": 0.0, "goal": [5, 0]},
                                     {"x": 1.0, "y": 0.0, "yaw": math.pi, "goal": [-5, 0]}]}
    cfg = CFG10
    scene = scene_from_dict(d, cfg)
    with BulletWorld(scene, cfg) as w:
        z = w.scan()
        mid = cfg.lidar.beam_count // 2  # beams 64/65 straddle the heading
        assert np.all(np.abs(z[:, mid] - (1.0 - cfg.robot.radius)) < 5e-3)
        assert z[0, 0] == cfg.lidar.max_range and z[0, -1] == cfg.lidar.max_range  # nothing else (own body unseen)
        noisy = w.lidar.noisy(z, np.random.default_rng(0))
        assert np.all(np.abs(noisy - z) <= preset("multi-10").lidar.noise_clip + 1e-12) or cfg.lidar.noise_std == 0


def test_lidar_section_switch():
    """``RobotParams.lidar_section_radius``: the others see a turret of that radius in the scan
    plane; the body below still collides at 0.18 m; None keeps the URDF as it was."""
    from pybullet_check.robot import urdf
    assert "turret" not in urdf() and urdf().count("<collision>") == 5  # body, 2 wheels, 2 casters
    d = {"obstacles": [], "agents": [{"x": 0.0, "y": 0.0, "yaw": 0.0, "goal": [5, 0]},
                                     {"x": 1.0, "y": 0.0, "yaw": math.pi, "goal": [-5, 0]}]}
    scene = scene_from_dict(d, CFG10)
    with BulletWorld(scene, CFG10, RobotParams(lidar_section_radius=0.10)) as w:
        z = w.scan()
        mid = CFG10.lidar.beam_count // 2
        assert np.all(np.abs(z[:, mid] - (1.0 - 0.10)) < 5e-3)
        w.place(np.array([[0.0, 0.0], [0.355, 0.0]]), np.array([0.0, math.pi]))
        pb.stepSimulation(physicsClientId=w.cid)
        assert w.in_contact().all()  # the bodies below the plane touch at 2 x 0.18 m


# ------------------------------------------------------------------------------------------
# motion
# ------------------------------------------------------------------------------------------
def test_drive_straight_and_turn_in_place():
    cfg = preset("single-5").without_noise()
    dt = cfg.robot.dt
    cmds = rollout.straight(2.0, dt)
    b = rollout.bullet_rollout(cmds, cfg)["pose"]
    s = rollout.surrogate_rollout(cmds, cfg)[0]
    assert abs(b[-1, 0] - s[-1, 0]) < 0.02 and b[-1, 0] > 1.9  # ~2 m minus the acceleration ramp
    assert abs(b[-1, 1]) < 1e-3 and abs(b[-1, 2]) < math.radians(0.1)
    cmds = rollout.rotate(2.0, dt)
    b = rollout.bullet_rollout(cmds, cfg)["pose"]
    s = rollout.surrogate_rollout(cmds, cfg)[0]
    assert np.linalg.norm(b[-1, :2]) < 5e-3  # turns on the spot
    turned = np.unwrap(b[:, 2])[-1]
    # PyBullet's motor ramps within each step: a constant lag of ~3/8 step of the yaw rate (~1.1 deg)
    assert abs(turned - np.unwrap(s[:, 2])[-1]) < math.radians(1.5) and turned > 2 * math.pi * 0.97


def test_surrogate_rollout_is_navenv():
    """rollout.surrogate_rollout == NavEnv.step_command in an empty scene (noise off)."""
    from lstp_jax.env import NavEnv
    cfg = preset("single-5").without_noise()
    cfg = cfg.override(episode={"max_steps": 10_000}).eval_mode()
    scene = scene_from_dict({"arena": [1800.0, 1800.0], "obstacles": [],
                             "agents": [{"x": 0.0, "y": 0.0, "yaw": 0.0, "goal": [900.0, 0.0]}]}, cfg)
    env = NavEnv(cfg, scene)
    cmds = rollout.random_commands(1.0, cfg.robot.dt, np.random.default_rng(1))
    state, _ = env.reset_to(jax.random.PRNGKey(0), scene)
    step = jax.jit(env.step_command)
    poses = []
    for c in cmds:
        state, *_ = step(jax.random.PRNGKey(1), state, jnp.asarray(c[None], jnp.float32))
        poses.append([float(state.pos[0, 0]), float(state.pos[0, 1]), float(state.yaw[0])])
    s = rollout.surrogate_rollout(cmds, cfg)[0, 1:]
    np.testing.assert_allclose(np.asarray(poses), s, atol=1e-5)


def test_collision_and_freeze():
    """Driving into an upright cylinder (a mesh prism) stops at it and is detected; a frozen
    robot stays put."""
    cfg = preset("single-5").without_noise()
    d = {"obstacles": [{"shape": "cylinder", "x": 1.2, "y": 0.0, "yaw": 0.0}],
         "agents": [{"x": 0.0, "y": 0.0, "yaw": 0.0, "goal": [3, 0]}, {"x": 0.0, "y": 2.0, "yaw": 0.0, "goal": [3, 2]}]}
    scene = scene_from_dict(d, cfg)
    with BulletWorld(scene, cfg) as w:
        w.freeze(1)
        touched = False
        for _ in range(90):
            w.step(np.array([[1.0, 0.0], [1.0, 0.0]]))
            touched |= bool(w.in_contact()[0])
        pos, _ = w.poses()
        assert touched
        assert 1.2 - 0.5 - 0.18 - 0.02 < pos[0, 0] < 1.2 - 0.5 - 0.18 + 0.005  # stopped at the surface
        np.testing.assert_allclose(pos[1], [0.0, 2.0], atol=1e-4)  # frozen


# ------------------------------------------------------------------------------------------
# what a collision hit
# ------------------------------------------------------------------------------------------
def _constant_actor(cmd):
    cmd = np.asarray(cmd, np.float64)
    return lambda frames, vel, pos, yaw, vxy, goal, active, obstacles: cmd


def test_hit_head_on_robots_report_each_other():
    """Two robots driven head-on at 0.5 m/s each: both collide at the same step, robot-robot with
    each other's index, relative and closing speed = the sum of their speeds, contact dead ahead;
    ``BulletWorld.contacts`` finds the contacts ``in_contact`` does."""
    from pybullet_check.eval import run_bullet_episode
    cfg = preset("single-5").without_noise().override(world={"num_agents": 2}).eval_mode()
    scene = scene_from_dict({"arena": [8, 8], "obstacles": [],
                             "agents": [{"x": -1.0, "y": 0.5, "yaw": 0.0, "goal": [3.0, 0.5]},
                                        {"x": 1.0, "y": 0.5, "yaw": math.pi, "goal": [-3.0, 0.5]}]}, cfg)
    r = run_bullet_episode(scene, cfg, _constant_actor([[0.5, 0.0], [0.5, 0.0]]), np.random.default_rng(0),
                           max_steps=200)
    h = r["hit"]
    assert r["collided"].all() and r["steps"][0] == r["steps"][1]
    assert list(h["kind"]) == ["robot", "robot"] and list(h["index"]) == [1, 0]
    np.testing.assert_allclose(h["speed"], 1.0, atol=0.02)
    np.testing.assert_allclose(h["closing_speed"], 1.0, atol=0.02)
    assert np.all(np.abs(h["bearing_deg"]) < 1.0)
    # the surrogate's closed form: contact after (2 - 0.36 - 0.01) m at 1 m/s closing, ~1.63 s
    assert abs(r["steps"][0] * cfg.robot.dt - 1.63) < 0.1
    with BulletWorld(scene, cfg) as w:
        for _ in range(120):
            w.step(np.array([[0.5, 0.0], [0.5, 0.0]]))
            assert [c is not None for c in w.contacts()] == list(w.in_contact())


@pytest.mark.parametrize("criterion", ["both", "contact"])
def test_hit_obstacle_reports_its_slot(criterion):
    """A robot driven into the second of three obstacles reports that obstacle's slot, its own
    speed, bearing 0 -- by the clearance (the default) or by the contact point alone; a robot
    driven into an arena wall reports a wall."""
    from pybullet_check.eval import run_bullet_episode
    cfg = preset("single-5").without_noise().override(world={"num_agents": 2, "walls": True}).eval_mode()
    obstacles = [{"shape": "sphere", "x": -3.0, "y": -3.0}, {"shape": "cylinder", "x": 2.0, "y": -2.0},
                 {"shape": "cube", "x": 3.0, "y": 3.0}]
    scene = scene_from_dict({"arena": [8, 8], "obstacles": obstacles,
                             "agents": [{"x": 0.0, "y": -2.0, "yaw": 0.0, "goal": [3.5, -3.5]},
                                        {"x": 0.0, "y": 2.0, "yaw": math.pi / 2, "goal": [-2.0, -1.0]}]}, cfg)
    r = run_bullet_episode(scene, cfg, _constant_actor([[0.8, 0.0], [0.8, 0.0]]), np.random.default_rng(0),
                           max_steps=300, criterion=criterion)
    h = r["hit"]
    assert r["collided"].all()
    assert (h["kind"][0], h["index"][0]) == ("obstacle", 1)
    assert abs(h["bearing_deg"][0]) < 1.0
    assert h["kind"][1] == "wall" and int(np.asarray(scene.obstacles.shape)[h["index"][1]]) == 4
    assert abs(h["bearing_deg"][1]) < 1.0
    if criterion == "contact":
        # one step later than the clearance; Bullet may push back within its contact margin
        # before any penetration (the mesh cylinder: the robot is down to ~0.1 m/s by then)
        assert list(h["via"]) == ["contact", "contact"] and (h["depth"] > 0).all()
        assert (h["speed"] <= 0.81).all() and (h["gap"] < 0.005).all()
    else:
        np.testing.assert_allclose(h["speed"], 0.8, atol=0.02)
        assert all(v in ("clearance", "both") for v in h["via"]) and (h["gap"] < cfg.reward.collision_distance).all()


def test_orca_skips_the_scans_with_the_same_outcomes(monkeypatch):
    """NH-ORCA does not read the LiDAR, so its PyBullet episode casts no rays (``BlindActor``) and
    ends exactly as the same actor does with every scan taken and its noise drawn: the same
    per-robot outcomes, steps, hits and path, on a ten-robot scene with obstacles and noise on."""
    from pybullet_check.eval import BlindActor, load_policy, make_bullet_actor, run_bullet_episode
    from lstp_jax.protocols import eval_config
    cfg = eval_config("table2", max_steps=240)  # 4 s at 60 Hz: ten robots among obstacles, LiDAR noise on
    assert cfg.lidar.noise_std > 0
    scene = sample_scene(jax.random.PRNGKey(5), cfg)
    actor = make_bullet_actor(load_policy("orca"), cfg)
    assert isinstance(actor, BlindActor) and not actor.reads_scan
    scans = []
    real_scan = BulletWorld.scan
    monkeypatch.setattr(BulletWorld, "scan", lambda self, *a, **k: scans.append(1) or real_scan(self, *a, **k))
    blind = run_bullet_episode(scene, cfg, actor, np.random.default_rng(7), record=True)
    assert scans == []
    seeing = run_bullet_episode(scene, cfg, lambda *a: actor(*a), np.random.default_rng(7), record=True)
    assert len(scans) > 1  # the plain callable is taken to read its frames: every step scanned
    for k in ("arrived", "collided", "steps", "path"):
        np.testing.assert_array_equal(blind[k], seeing[k])
    for k in blind["hit"]:
        np.testing.assert_array_equal(blind["hit"][k], seeing["hit"][k])
    assert np.ptp(blind["path"][:, :, 0]) > 0.5  # the robots moved


def test_pybullet_blind_benchmark_runs(tmp_path, capsys):
    """``benchmarks/pybullet_blind.py`` at a tiny size: its table, and a JSON whose two actors gave
    the same results; a bad count is refused with exit code 2."""
    import importlib
    bench = importlib.import_module("benchmarks.pybullet_blind")
    out = tmp_path / "blind.json"
    assert bench.main(["--episodes", "1", "--max-steps", "30", "--repeats", "1", "--json", str(out)]) == 0
    assert "| BlindActor (no scans) |" in capsys.readouterr().out
    d = json.loads(out.read_text())
    assert d["same_results"] is True and d["control_steps"] == 30 and d["speedup"] > 0
    assert bench.main(["--repeats", "0"]) == 2


def test_calibrated_config():
    from pybullet_check.calibrate import CALIBRATION_FILE, calibrated_config, load_calibration
    if not CALIBRATION_FILE.is_file():
        pytest.skip("no calibrated.json (run python -m pybullet_check.calibrate)")
    base = preset("multi-10")
    cal = calibrated_config(base)
    d = load_calibration()
    assert cal.dynamics.wheel_accel_max == pytest.approx(d["dynamics"]["wheel_accel_max"])
    assert cal.world == base.world and cal.lidar == base.lidar and cal.robot == base.robot
    assert d["after"]["calibrated"]["mean_final_pos_err_m"] <= 0.05


# ------------------------------------------------------------------------------------------
# the commands
# ------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def tiny_ckpt(tmp_path_factory):
    from lstp_jax.ppo import PPOConfig
    from lstp_jax.train import TrainConfig, train
    out = tmp_path_factory.mktemp("tiny_run")
    train(TrainConfig(preset="single-5", curriculum=False, net_hidden=8, num_envs=2, max_steps=30,
                      ppo=PPOConfig(rollout_len=8, minibatches=2, epochs=1), total_steps=16, progress=False,
                      tensorboard=False, out=str(out)))
    return out


def test_eval_command_one_episode(tiny_ckpt, tmp_path, capsys):
    from pybullet_check.eval import main
    out = tmp_path / "ev.json"
    rc = main([str(tiny_ckpt), "--protocol", "table1", "--episodes", "1", "--max-steps", "30", "--json", str(out),
               "--no-progress"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "PyBullet" in text and "SR %" in text and "gap" in text
    doc = json.loads(out.read_text())
    assert doc["surrogate"]["trials"] == doc["pybullet"]["trials"] == 1
    assert set(doc["gap"]) == {"SR", "CR", "TR", "AS"}
    assert doc["records"][0]["pybullet"] in ("success", "collision", "trap")
    assert doc["max_steps"] == 30
    assert "| collision kind | surrogate | PyBullet |" in text and "| robot-robot |" in text
    assert set(doc["collision_kinds"]) == {"surrogate", "pybullet"}
    rec = doc["records"][0]
    assert {"surrogate_hit", "pybullet_hit"} <= set(rec)
    assert (rec["pybullet_hit"] is None) == (rec["pybullet"] != "collision")


def test_eval_orig_world_starts_on_the_circle(tiny_ckpt, tmp_path, capsys):
    """table1-orig in PyBullet: the same circle scene as the surrogate (start 17 m out)."""
    from pybullet_check.eval import episode_scenes, eval_config, main
    cfg = eval_config("table1-orig", None, 30)
    sc = episode_scenes(cfg, 0, 1, None)[0]
    np.testing.assert_allclose(np.linalg.norm(np.asarray(sc.start_pos), axis=-1), 17.0, rtol=1e-5)
    out = tmp_path / "orig.json"
    assert main([str(tiny_ckpt), "--protocol", "table1-orig", "--episodes", "1", "--max-steps", "30",
                 "--json", str(out), "--no-progress"]) == 0
    doc = json.loads(out.read_text())
    assert doc["protocol"] == "table1-orig" and doc["pybullet"]["trials"] == 1
    capsys.readouterr()


def test_eval_missing_checkpoint_exits_2(tmp_path, capsys):
    from pybullet_check.eval import main
    assert main([str(tmp_path / "nope"), "--no-progress"]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_fidelity_command_short(tmp_path, capsys):
    out = tmp_path / "fid"
    js = tmp_path / "fid.json"
    assert fidelity.main(["--seconds", "0.5", "--random", "1", "--noise-seeds", "2", "--out", str(out),
                          "--json", str(js), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "straight" in text and "random" in text
    doc = json.loads(js.read_text())
    assert doc["models"]["default"]["summary"]["straight"]["pos_err_m"][0] < 0.02
    assert (out / "fidelity.png").stat().st_size > 10_000


def test_nelder_mead_and_calibrate_command(tmp_path, capsys):
    from pybullet_check.calibrate import calibrated_config, main, nelder_mead
    x, fx, _ = nelder_mead(lambda p: (p[0] - 1) ** 2 + 10 * (p[1] + 2) ** 2, [0.0, 0.0], [0.5, 0.5], max_iter=400)
    np.testing.assert_allclose(x, [1.0, -2.0], atol=1e-3)
    out = tmp_path / "cal.json"
    assert main(["--train", "1", "--test", "1", "--seconds", "1", "--out", str(out), "--no-progress"]) == 0
    assert "calibrated (after)" in capsys.readouterr().out
    doc = json.loads(out.read_text())
    assert 3.0 < doc["dynamics"]["wheel_accel_max"] < 9.0
    cal = calibrated_config(preset("single-5"), out)
    assert cal.dynamics.wheel_accel_max == pytest.approx(doc["dynamics"]["wheel_accel_max"])


def test_fidelity_gap_benchmark_runs(tiny_ckpt, tmp_path, capsys):
    """benchmarks/fidelity_gap.py on one short table1 episode, three variants: one row each, the
    simulator a variant does not change is shared with the baseline, bad names exit 2."""
    from benchmarks import fidelity_gap as fg
    names = ("baseline", "pybullet-contact-only", "surrogate-no-slip", "surrogate-reseeded")
    doc = fg.run(str(tiny_ckpt), "table1", 1, 0, names, max_steps=30, progress=False)
    assert [r["variant"] for r in doc["rows"]] == list(names)
    base, contact, noslip, reseeded = doc["variants"]
    assert contact["surrogate"] == base["surrogate"] and noslip["pybullet"] == base["pybullet"]
    assert reseeded["pybullet"] == base["pybullet"] and reseeded["noise_offset"]["surrogate"] == 1000
    assert doc["rows"][0]["self_surrogate"] == 100.0 and doc["rows"][0]["self_pybullet"] == 100.0
    assert doc["rows"][1]["self_surrogate"] == 100.0  # the surrogate side is shared with the baseline
    assert contact["bullet_options"] == {"criterion": "contact"}
    assert noslip["surrogate_dynamics_config"]["slip_std"] == 0.0
    assert {"surrogate_hit", "pybullet_hit"} <= set(base["records"][0])
    assert "| variant | SR surrogate % |" in fg.markdown(doc)
    assert fg.main(["--checkpoint", str(tiny_ckpt), "--variants", "nope"]) == 2
    assert "unknown variant" in capsys.readouterr().err


def test_fidelity_gap_surrogate_only_runs_no_pybullet(tiny_ckpt, capsys, monkeypatch):
    """``--surrogate-only``: the surrogate's rows equal those of a full run, PyBullet never runs
    (its results function is made to fail), the table's PyBullet cells are dashes, and a variant
    that changes PyBullet is refused before any work."""
    from benchmarks import fidelity_gap as fg
    names = ("baseline", "surrogate-reseeded")
    full = fg.run(str(tiny_ckpt), "table1", 1, 0, names, max_steps=30, progress=False)

    def no_bullet(*a, **k):
        raise AssertionError("PyBullet ran under surrogate_only")
    monkeypatch.setattr(fg, "_bullet_results", no_bullet)
    doc = fg.run(str(tiny_ckpt), "table1", 1, 0, names, max_steps=30, progress=False, surrogate_only=True)
    for a, b in zip(full["rows"], doc["rows"]):
        assert (a["SR_surrogate"], a["self_surrogate"], a["kinds_surrogate"]) == (
            b["SR_surrogate"], b["self_surrogate"], b["kinds_surrogate"])
        assert math.isnan(b["SR_pybullet"]) and math.isnan(b["agreement"])
    assert [r["surrogate"] for r in doc["variants"][1]["records"]] == [
        r["surrogate"] for r in full["variants"][1]["records"]]
    row = fg.markdown(doc).splitlines()[-1]
    assert row.startswith("| surrogate-reseeded |") and "| – |" in row
    assert fg.main(["--checkpoint", str(tiny_ckpt), "--surrogate-only", "--variants", "baseline,pybullet-480hz"]) == 2
    assert "leave PyBullet alone" in capsys.readouterr().err


def test_bullet_results_in_worker_processes_equal_one_process(tiny_ckpt):
    """``bullet_results`` with two spawned worker processes gives the same per-trial outcomes, steps
    and hits as one process: each episode's LiDAR noise comes from its own (seed, episode) stream.
    A bad worker count is refused before any work."""
    from pybullet_check.eval import EvalError, bullet_results, episode_scenes, eval_config, load_policy
    policy = load_policy(str(tiny_ckpt))
    cfg = eval_config("table2", policy.config, 20)
    scenes = episode_scenes(cfg, 0, 3, None)
    seen = []
    one = bullet_results(policy, cfg, scenes, 0, on_episode=lambda e, r: seen.append(e))
    two = bullet_results(policy, cfg, scenes, 0, workers=2)
    assert seen == [0, 1, 2] and one["steps"].shape == (3, 10)
    for k in ("arrived", "collided", "steps"):
        np.testing.assert_array_equal(one[k], two[k])
    for k in one["hit"]:
        np.testing.assert_array_equal(one["hit"][k], two["hit"][k])
    assert one["control_steps"] == two["control_steps"] > 0
    with pytest.raises(EvalError, match="workers"):
        bullet_results(policy, cfg, scenes, 0, workers=0)


_ORPHAN_SCRIPT = '''
import multiprocessing as mp, pathlib, sys, time

def child(ready, watch):
    if watch:
        from pybullet_check.eval import exit_with_parent
        exit_with_parent(0.05)
    pathlib.Path(ready).write_text("ready")
    time.sleep(120)

if __name__ == "__main__":
    p = mp.get_context("spawn").Process(target=child, args=(sys.argv[1], sys.argv[2] == "1"))
    p.start()
    print(p.pid, flush=True)
    time.sleep(120)
'''


@pytest.mark.parametrize("watch", [True, False])
def test_a_worker_exits_when_its_parent_is_killed(tmp_path, watch):
    """A spawned worker with ``exit_with_parent`` is gone within seconds of its parent's SIGKILL
    (the case of an interrupted ``--workers`` run); without it (the control) it lives on."""
    import os
    import signal
    import subprocess
    import sys
    import time
    script, ready = tmp_path / "orphan.py", tmp_path / "ready"
    script.write_text(_ORPHAN_SCRIPT)
    root = str(Path(__file__).resolve().parents[1])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")])}
    parent = subprocess.Popen([sys.executable, str(script), str(ready), "1" if watch else "0"],
                              stdout=subprocess.PIPE, text=True, env=env)
    child = int(parent.stdout.readline())
    t0 = time.time()
    while not ready.exists() and time.time() - t0 < 60:
        time.sleep(0.05)
    assert ready.exists()
    parent.send_signal(signal.SIGKILL)
    parent.wait()

    def alive() -> bool:
        try:
            os.kill(child, 0)
        except ProcessLookupError:
            return False
        with open(f"/proc/{child}/stat") as f:  # an exited, unreaped child is a zombie
            return f.read().split(")")[-1].split()[0] != "Z"

    t0 = time.time()
    while alive() and time.time() - t0 < 5:
        time.sleep(0.05)
    try:
        assert alive() != watch
    finally:
        if alive():
            os.kill(child, signal.SIGKILL)


def test_bullet_episode_spaced_frame_stack():
    """With ``lidar.frame_stride = 3`` the PyBullet harness hands the actor the scans of steps
    t - 12, t - 9, ..., t (the first scan standing in for the missing ones), as NavEnv does."""
    from pybullet_check.eval import run_bullet_episode
    cfg = preset("single-5").without_noise().eval_mode().override(lidar={"frame_stride": 3}, robot={"dt": 1 / 15})
    scene = scene_from_dict({"arena": [8, 8], "obstacles": [{"shape": "cube", "x": 1.5, "y": 0.0, "yaw": 0.3}],
                             "agents": [{"x": -1.0, "y": 0.0, "yaw": 0.0, "goal": [-1.0, 3.5]}]}, cfg)
    got = []

    def turning(frames, vel, pos, yaw, vxy, goal, active, obstacles):
        got.append(np.array(frames))
        return np.array([[0.0, 1.5]])  # turn in place: the cube sweeps through the field of view

    run_bullet_episode(scene, cfg, turning, np.random.default_rng(0), max_steps=30)
    got = np.stack(got)[:, 0]  # (T, 5, B)
    assert got.shape[1:] == (5, cfg.lidar.beam_count)
    newest = got[:, -1]
    assert np.abs(np.diff(newest, axis=0)).max() > 0.1  # the scans change from step to step
    for t in range(len(got)):
        np.testing.assert_array_equal(got[t], newest[[max(0, t - j) for j in (12, 9, 6, 3, 0)]])


def test_stall_clock_in_pybullet_matches_the_surrogate():
    """``StallActor``: the clock ``run_bullet_episode`` passes counts dt per step while a robot stands
    and restarts as it closes in, step by step as the surrogate's ``Observation.stall`` for the same
    commands (stand 20 steps, then drive at the goal)."""
    import jax
    import jax.numpy as jnp

    from lstp_jax.env import NavEnv
    from pybullet_check.eval import StallActor, run_bullet_episode
    cfg = preset("single-5").without_noise().eval_mode()
    scene = scene_from_dict({"arena": [8, 8], "obstacles": [],
                             "agents": [{"x": -2.0, "y": 0.0, "yaw": 0.0, "goal": [2.0, 0.0]}]}, cfg)
    plan = lambda t: np.array([[0.0, 0.0]]) if t < 20 else np.array([[0.6, 0.0]])  # noqa: E731
    seen = []

    def act(frames, vel, pos, yaw, vxy, goal, active, obstacles, stall):
        seen.append(float(stall[0]))
        return plan(len(seen) - 1)

    run_bullet_episode(scene, cfg, StallActor(act), np.random.default_rng(0), max_steps=80)
    env = NavEnv(cfg, scene)
    step = jax.jit(env.step_command)
    state, obs = env.reset(jax.random.PRNGKey(0))
    ref = []
    for t in range(80):
        ref.append(float(obs.stall[0]))
        state, obs, *_ = step(jax.random.PRNGKey(t), state, jnp.asarray(plan(t), jnp.float32))
    dt = cfg.robot.dt
    np.testing.assert_allclose(seen[:21], np.arange(21) * dt, atol=1e-6)  # standing: dt per step
    assert min(seen[40:]) == 0.0 and max(seen[40:]) < 0.25  # driving at 0.6 m/s: a restart every 0.1 m, 0.17 s
    # the restarts: the first at the same step, then one every 0.1 m; PyBullet's robot runs a few
    # per cent faster than the surrogate's (docs/fidelity.md), so its period may be a step shorter
    r_pb = [t for t in range(1, len(seen)) if seen[t] == 0.0]
    r_ref = [t for t in range(1, len(ref)) if ref[t] == 0.0]
    assert len(r_pb) >= 4 and len(r_ref) >= 4 and abs(r_pb[0] - r_ref[0]) <= 1, (seen, ref)
    assert abs(np.diff(r_pb).mean() - np.diff(r_ref).mean()) <= 1.0, (r_pb, r_ref)
