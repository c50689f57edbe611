"""evaluate: a tiny trained run through the API and the CLI, NH-ORCA on a JSON scenario with a
plot, clear errors for missing / broken checkpoints, determinism for a seed.

Compile once per module: the API and CLI calls share shapes (same protocol, episodes, batch,
chunk), so the CLI reuses the API's jitted functions (in-process ``main``).
"""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lstp_jax import evaluate as ev
from lstp_jax.protocols import eval_config
from lstp_jax.config import preset

KW = dict(episodes=3, seed=3, max_steps=20, chunk=10, batch_agents=2)  # 2 slots, refilled once
CLI = ["--protocol", "table1", "--episodes", "3", "--seed", "3", "--max-steps", "20", "--chunk", "10",
       "--batch-agents", "2", "--no-progress"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    from lstp_jax.ppo import PPOConfig
    from lstp_jax.train import TrainConfig, train
    out = tmp_path_factory.mktemp("tiny_run")
    return train(TrainConfig(preset="single-5", curriculum=False, net_hidden=8, num_envs=2, max_steps=30,
                             ppo=PPOConfig(rollout_len=8, minibatches=2, epochs=1), total_steps=16,
                             progress=False, tensorboard=False, out=str(out)))


@pytest.fixture(scope="module")
def api_result(run_dir):
    return ev.evaluate_policy(str(run_dir), "table1", **KW)


def test_eval_config_world_rate_and_time_limit():
    base = preset("single-5").override(robot={"dt": 1 / 40}, episode={"max_steps": 30})
    c = eval_config("table2", base)
    assert c.world == preset("multi-10").world and c.episode.mode == "eval"
    assert c.robot.dt == 1 / 40 and c.episode.max_steps == round(2500 / 60 * 40)  # same 41.7 s
    assert eval_config("table1").episode.max_steps == 2500
    assert eval_config("table1", max_steps=120).episode.max_steps == 120
    with pytest.raises(ValueError, match="unknown protocol"):
        eval_config("table3")
    c = eval_config("table1-orig", base)  # the original code's world, 120 s at 40 Hz
    assert c.world == preset("orig-single-30").world and c.world.layout == "circle"
    assert c.episode.max_steps == 120 * 40


def test_eval_measures_contact_whatever_margin_training_used():
    from lstp_jax.train import TrainConfig
    trained = TrainConfig(collision_distance=0.05, r_collision=-7.0).env_config("single-30")
    assert trained.reward.collision_distance == 0.05
    c = eval_config("table1", trained)
    assert c.reward.collision_distance == preset("single-30").reward.collision_distance == 0.01
    assert c.reward.r_collision == -7.0  # the rest of the training reward is kept (reported, not scored)
    with pytest.raises(ValueError, match="--collision-distance"):
        TrainConfig(collision_distance=0.0).validate()


def test_frame_stride_reaches_the_clone_and_the_evaluation():
    """``--frame-stride`` sets the training stages' LiDAR stack, the DAgger warm start's and, through
    the checkpoint's config, the evaluation's (the protocol replaces the world, not the sensor)."""
    from lstp_jax.train import TrainConfig
    tc = TrainConfig(frame_stride=5)
    trained = tc.env_config("single-30")
    assert trained.lidar.frame_stride == 5 and trained.lidar.history == 21
    assert tc.imitation_config("unused").env_config("single-30").lidar.frame_stride == 5
    assert eval_config("table2-orig", trained).lidar.frame_stride == 5
    assert preset("single-30").lidar.frame_stride == 1  # the spec's consecutive scans
    with pytest.raises(ValueError, match="--frame-stride = 0"):
        TrainConfig(frame_stride=0).validate()
    with pytest.raises(ValueError, match="lidar.frame_stride"):
        preset("single-30").override(lidar={"frame_stride": 0})
    with pytest.raises(ValueError, match="lidar.stall_progress"):
        preset("single-30").override(lidar={"stall_progress": 0.0})


def test_range_encoding_reaches_the_clone_and_the_checkpoint_network():
    """``--range-encoding log`` reaches the DAgger warm start's network and the network kwargs a
    checkpoint records (which evaluation, PyBullet and export rebuild the network from)."""
    from lstp_jax.train import TrainConfig
    tc = TrainConfig(range_encoding="log")
    for kw in (tc.net_kwargs("single-30"), tc.imitation_config("unused").net_kwargs()):
        assert kw["range_encoding"] == "log" and kw["range_floor"] == 0.18
    assert "range_encoding" not in TrainConfig().net_kwargs("single-30")  # the spec's linear: as before
    with pytest.raises(ValueError, match="--range-encoding = 'sqrt'"):
        TrainConfig(range_encoding="sqrt").validate()


def test_api_summary_and_determinism(run_dir, api_result):
    r = api_result
    assert r["trials"] == 3 and r["protocol"] == "table1" and r["policy"].startswith("LSTP-Net")
    assert r["SR"] + r["CR"] + r["TR"] == pytest.approx(100.0)
    assert r["max_steps"] == 20 and r["env_config"]["world"]["num_obstacles"] == 30  # protocol world
    assert r["env_config"]["episode"]["mode"] == "eval" and r["deterministic"]
    assert [x["episode"] for x in r["records"]] == [0, 1, 2]
    assert all(1 <= x["steps"] <= 20 for x in r["records"])
    assert all(x["steps"] == 20 for x in r["records"] if x["outcome"] == "trap")
    again = ev.evaluate_policy(str(run_dir), "table1", **KW)
    assert again["records"] == r["records"]


def test_cli_table_and_json(run_dir, api_result, tmp_path, capsys):
    out = tmp_path / "res.json"
    assert ev.main([str(run_dir)] + CLI + ["--json", str(out)]) == 0
    text = capsys.readouterr().out
    lines = text.splitlines()
    assert lines[0].startswith("| Table I") and lines[0].endswith("| SR % | CR % | TR % | AS | trials |")
    assert any(ln.startswith("| LSTP-Net (") for ln in lines) and "| LSTP-Net (paper) | 98.20 |" in text
    doc = json.loads(out.read_text())
    (res,) = doc["results"]
    for k in ("policy", "protocol", "trials", "SR", "CR", "TR", "AS", "SR_ci", "CR_ci", "TR_ci", "records"):
        assert k in res
    assert res["records"] == api_result["records"] and res["trials"] == 3
    assert res["SR"] + res["CR"] + res["TR"] == pytest.approx(100.0)


def test_missing_checkpoint_exit_2(tmp_path, capsys):
    missing = tmp_path / "no_such_run"
    assert ev.main([str(missing)] + CLI) == 2
    err = capsys.readouterr().err
    assert str(missing) in err and "does not exist" in err
    broken = tmp_path / "broken_run"
    (broken / "checkpoints" / "step_000000001").mkdir(parents=True)
    assert ev.main(["orca", str(broken)] + CLI) == 2  # fails before orca runs
    err = capsys.readouterr().err
    assert str(broken) in err and "no complete checkpoint" in err
    # the real command's exit code
    p = subprocess.run([sys.executable, "-m", "lstp_jax.evaluate", str(missing), "--protocol", "table2"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and str(missing) in p.stderr and p.stdout == ""


def test_orca_scenario_swap_and_plot(tmp_path, capsys):
    """Two robots swapping (a folder of two mirrored scenes: same shapes, one compile)."""
    folder = tmp_path / "scenes"
    folder.mkdir()
    for name, y in (("swap_a.json", 0.0), ("swap_b.json", -1.0)):
        (folder / name).write_text(json.dumps({
            "arena": [8.0, 8.0],
            "obstacles": [{"shape": "cube", "x": 0.0, "y": 3.0, "yaw": 0.3}],
            "agents": [{"x": -2.0, "y": y, "yaw": 0.0, "goal": [2.0, y]},
                       {"x": 2.0, "y": y, "yaw": 3.14159, "goal": [-2.0, y]}]}))
    out, png = tmp_path / "swap.out.json", tmp_path / "swap.png"
    assert ev.main(["orca", "--scenario", str(folder), "--max-steps", "600", "--json", str(out),
                    "--plot", str(png), "--plot-episodes", "1", "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "| Scenario swap_a.json" in text and "| Scenario swap_b.json" in text
    assert text.count("| NH-ORCA | 100.00") == 2
    doc = json.loads(out.read_text())
    assert [r["protocol"] for r in doc["results"]] == ["scenario:swap_a.json", "scenario:swap_b.json"]
    assert "commit" in doc["code"] and "orca_sha256" in doc["code"]
    for res in doc["results"]:
        assert res["trials"] == 2 and res["SR"] == 100.0 and res["CR"] == 0.0
        assert all(100 < x["steps"] < 600 for x in res["records"])
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    import matplotlib.image
    assert matplotlib.image.imread(png).shape[0] > 100


def test_results_do_not_depend_on_the_batch_size(run_dir):
    """Episode e's scene, reset and step keys depend only on (seed, e): one slot refilled five
    times and four slots refilled at other moments give the same per-trial outcomes."""
    kw = dict(episodes=6, seed=5, max_steps=60, chunk=10, stochastic=True)
    one = ev.evaluate_policy(str(run_dir), "table1", batch_agents=1, **kw)
    four = ev.evaluate_policy(str(run_dir), "table1", batch_agents=4, **kw)
    assert one["records"] == four["records"]
    assert len({r["steps"] for r in one["records"]}) > 1  # episodes end at different times: refills differ


def test_noise_seed_keeps_the_scenes_and_changes_the_noise(run_dir):
    """``noise_seed`` (the fidelity benchmark's reseeded variants): the scenes of ``seed`` under the
    noise streams of another seed; ``noise_seed == seed`` is the default run."""
    kw = dict(episodes=2, seed=5, max_steps=20, trajectories=2)
    base = ev.evaluate_policy(str(run_dir), "table1", **kw)
    same = ev.evaluate_policy(str(run_dir), "table1", noise_seed=5, **kw)
    other = ev.evaluate_policy(str(run_dir), "table1", noise_seed=1005, **kw)
    assert same["records"] == base["records"] and other["noise_seed"] == 1005 and base["noise_seed"] == 5
    for b, o in zip(base["trajectories"], other["trajectories"]):
        assert np.array_equal(b["scene"].start_pos, o["scene"].start_pos)
        assert np.array_equal(b["scene"].obstacles.pos, o["scene"].obstacles.pos)
        assert np.allclose(b["path"][0], o["path"][0])  # same start
        assert not np.allclose(b["path"][1:], o["path"][1:], atol=1e-6)  # other slip / LiDAR noise


# ------------------------------------------------------------------------------------------
# what the collisions hit
# ------------------------------------------------------------------------------------------
def test_records_say_what_a_collision_hit():
    """Constant commands through the evaluation loop: two robots head-on at 0.5 m/s each, a third
    into the cylinder of slot 1; the records carry kind, index, speeds, bearing, step and time,
    ``collision_kinds`` counts them, and the slot refill resets the latched hits."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    from lstp_jax import metrics
    from lstp_jax.scenario import scene_from_dict

    cfg = preset("single-5").without_noise().override(world={"num_agents": 3}, episode={"max_steps": 200}).eval_mode()
    obstacles = [{"shape": "sphere", "x": -3.0, "y": -3.0}, {"shape": "cylinder", "x": 2.0, "y": -2.0}]
    scene = scene_from_dict({"arena": [8, 8], "obstacles": obstacles,
                             "agents": [{"x": -1.0, "y": 1.0, "yaw": 0.0, "goal": [3.0, 1.0]},
                                        {"x": 1.0, "y": 1.0, "yaw": np.pi, "goal": [-3.0, 1.0]},
                                        {"x": 0.0, "y": -2.0, "yaw": 0.0, "goal": [3.5, -3.5]}]}, cfg)
    cmd = jnp.asarray([[0.5, 0.0], [0.5, 0.0], [0.8, 0.0]], jnp.float32)
    runner = ev._Runner(cfg, lambda params, key, state, obs: jnp.broadcast_to(cmd, state.pos.shape), chunk=50)
    scenes = ev._broadcast_scene(scene, 3)
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    res = ev.run_episodes(runner, None, scenes, keys, [0, 1, 2], batch=2)  # episode 2 refills a slot
    recs = metrics.make_records([0, 1, 2], res["arrived"], res["collided"], res["steps"],
                                hits=ev.hits_from_info(res["hit"]), dt=cfg.robot.dt)
    assert all(r["outcome"] == "collision" for r in recs)
    for e in range(3):
        r0, r1, r2 = recs[3 * e: 3 * e + 3]
        assert (r0["hit"]["kind"], r0["hit"]["index"], r1["hit"]["kind"], r1["hit"]["index"]) == ("robot", 1, "robot", 0)
        assert r0["hit"]["speed"] == pytest.approx(1.0, abs=1e-4) == r1["hit"]["closing_speed"]
        assert abs(r0["hit"]["bearing_deg"]) < 0.1 and r0["hit"]["step"] == r0["steps"] == r1["steps"]
        assert r0["hit"]["time_s"] == pytest.approx(r0["steps"] * cfg.robot.dt)
        assert (r2["hit"]["kind"], r2["hit"]["index"]) == ("obstacle", 1)
        assert r2["hit"]["speed"] == pytest.approx(0.8, abs=1e-4)
    assert recs[:3] == [dict(r, episode=0) for r in recs[6:]]  # the refilled slot: the same trial again
    kinds = metrics.collision_kinds(recs)
    assert (kinds["robot"], kinds["obstacle"], kinds["wall"], kinds["unknown"]) == (6, 3, 0, 0)
    assert kinds["speed"]["robot"] == pytest.approx(1.0, abs=1e-4)
    json.dumps(metrics.strict_json(recs))  # JSON-ready


# outcomes and steps of episodes 0-1 of table2-orig (seed 0) with the shipped checkpoints/lstp-a14
# (checkpoints/lstp until session 7),
# measured with the code before the collision records were added (commit 847135b)
_SHIPPED_TABLE2_ORIG = [
    [("c", 311), ("c", 277), ("s", 566), ("c", 280), ("c", 311), ("s", 573), ("s", 662), ("s", 561), ("c", 280), ("c", 277)],
    [("c", 246), ("s", 623), ("s", 557), ("c", 247), ("s", 585), ("c", 247), ("s", 621), ("s", 560), ("s", 625), ("c", 246)],
]


def test_shipped_outcomes_unchanged_and_hits_paired():
    """The collision records change no trajectory: the shipped LSTP-Net's 20 trials of table2-orig
    give the outcomes and steps they gave before; each robot-robot collision names a partner that
    collided at the same step naming it back."""
    from pathlib import Path
    ckpt = Path(__file__).resolve().parents[1] / "checkpoints" / "lstp-a14"
    if not ckpt.is_dir():
        pytest.skip("no checkpoints/lstp-a14")
    r = ev.evaluate_policy(str(ckpt), "table2-orig", episodes=2, seed=0)
    got = [[(x["outcome"][0], x["steps"]) for x in r["records"] if x["episode"] == e] for e in (0, 1)]
    assert got == _SHIPPED_TABLE2_ORIG
    by = {(x["episode"], x["agent"]): x for x in r["records"]}
    for (e, i), x in by.items():
        assert (x["hit"] is None) == (x["outcome"] != "collision")
        if x["hit"] and x["hit"]["kind"] == "robot":
            other = by[(e, x["hit"]["index"])]
            assert other["hit"]["kind"] == "robot" and other["hit"]["index"] == i and other["steps"] == x["steps"]
    assert r["collision_kinds"]["robot"] + r["collision_kinds"]["obstacle"] + r["collision_kinds"]["wall"] == 10


def test_passing_side_offsets_closed_form(capsys):
    """scripts/passing_side.py: a robot crossing from (5, 0) to (-5, 0) through (0, -1) passes 1 m to
    its left, one through (0, 0.5) 0.5 m to its right; a missing checkpoint exits 2."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    from passing_side import lateral_offsets, main, offsets_entering, passing_side
    t = np.linspace(0.0, 1.0, 101)[:, None]
    bump = np.sin(np.pi * t)
    a = np.concatenate([5 - 10 * t, -1.0 * bump], -1)
    b = np.concatenate([5 - 10 * t, 0.5 * bump], -1)
    paths = np.stack([a, b], 1)  # (T, A, 2)
    starts, goals = np.array([[5.0, 0.0], [5.0, 0.0]]), np.array([[-5.0, 0.0], [-5.0, 0.0]])
    np.testing.assert_allclose(lateral_offsets(paths, starts, goals), [1.0, -0.5], atol=1e-9)
    # before the meeting: a straight path 1 m to the left enters 3 m at an offset of exactly +1;
    # one that stays 4 m out never enters (NaN)
    straight = np.concatenate([5 - 10 * t, -np.ones_like(t)], -1)
    wide = np.concatenate([5 - 10 * t, -4.0 * np.ones_like(t)], -1)
    got = offsets_entering(np.stack([straight, wide], 1), starts, goals, 3.0)
    assert got[0] == pytest.approx(1.0, abs=1e-9) and np.isnan(got[1])
    assert offsets_entering(paths, starts, goals, 3.0)[0] == pytest.approx(np.sin(np.pi * 0.21), abs=1e-9)  # t = 0.21: r = 2.96 m
    assert main(["nowhere/ckpt"]) == 2 and "do not exist" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="not a circle swap"):  # refused before any evaluation
        passing_side("nowhere/ckpt", "table1")


def test_failure_anatomy_tables_on_hand_made_records(tmp_path, capsys):
    """scripts/failure_anatomy.py: two side swipes at speed and one slow head-on contact give the
    counted shares; outcomes split by the planner's detour ratio; a plan of another protocol gives
    no detour table, a missing or record-less file a one-line error."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    from failure_anatomy import collision_table, detour_table, main
    hit = lambda kind, speed, bearing, t: {"kind": kind, "index": 0, "speed": speed, "closing_speed": 0.2,  # noqa: E731
                                           "bearing_deg": bearing, "step": int(15 * t), "time_s": t}
    records = [
        {"episode": 0, "agent": 0, "outcome": "collision", "steps": 30, "hit": hit("obstacle", 0.95, 70.0, 2.0)},
        {"episode": 1, "agent": 0, "outcome": "collision", "steps": 90, "hit": hit("obstacle", 0.90, -80.0, 6.0)},
        {"episode": 2, "agent": 0, "outcome": "collision", "steps": 60, "hit": hit("robot", 0.30, 5.0, 4.0)},
        {"episode": 2, "agent": 1, "outcome": "success", "steps": 40, "hit": None},  # agent 0 hit it at 60
        {"episode": 3, "agent": 0, "outcome": "success", "steps": 50, "hit": None},
        {"episode": 4, "agent": 0, "outcome": "trap", "steps": 625, "hit": None},
    ]
    records[2]["hit"]["index"] = 1  # the robot hit is agent 1 of episode 2
    obst, robot = collision_table(records)
    shares = (obst["kind"], obst["n"], obst["fast_share"], obst["side_share"], obst["early_share"])
    assert shares == ("obstacle", 2, 1.0, 1.0, 0.5)
    assert obst["bearing_median"] == pytest.approx(75.0) and obst["speed_median"] == pytest.approx(0.925)
    assert (robot["n"], robot["fast_share"], robot["side_share"], robot["frozen"]) == (1, 0.0, 0.0, 1)
    assert obst["frozen"] is None
    plan = [{"episode": e, "agent": 0, "path_m": p, "straight_m": 4.0}
            for e, p in enumerate([4.2, 8.0, 5.0, 4.1, None])]
    rows = {r["detour"]: r for r in detour_table(records, plan)}
    assert rows["1.00-1.15"]["n"] == 2 and rows["1.00-1.15"]["success"] == 50.0  # ratios 1.05 and 1.025
    assert rows["1.15-1.60"]["collision"] == 100.0 and rows[">= 1.60"]["collision"] == 100.0
    assert rows["no path"]["trap"] == 100.0
    ev_json = tmp_path / "eval.json"
    ev_json.write_text(json.dumps({"results": [{"policy": "p", "protocol": "table2", "seed": 0, "trials": 6,
                                                "SR": 33.3, "CR": 50.0, "TR": 16.7, "records": records}]}))
    plan_json = tmp_path / "plan.json"
    plan_json.write_text(json.dumps({"plan": {"protocol": "table1", "seed": 0, "trials": plan}}))
    main([str(ev_json), "--plan", str(plan_json)])
    out = capsys.readouterr().out
    assert "| obstacle | 2 | 0.93 | 100 % |" in out and "no detour table" in out
    assert out.count("| 1 |\n") == 1  # the robot row: its one hit went into a robot that had arrived
    with pytest.raises(SystemExit, match="not a file"):
        main([str(tmp_path / "missing.json")])
    (tmp_path / "bad.json").write_text(json.dumps({"results": [{"policy": "p"}]}))
    with pytest.raises(SystemExit, match="no per-trial records"):
        main([str(tmp_path / "bad.json")])


def test_trap_anatomy_closed_form_and_on_a_run(run_dir, tmp_path, capsys):
    """scripts/trap_anatomy.py: a path that stops 4 m from the goal outside the arena is parked and
    at the edge; one still creeping (0.2 m in the last 4 s) inside is neither; on a run whose
    trials all time out (20 steps) every trial is a trap and is written to the JSON."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    from trap_anatomy import main, trap_facts
    dt = 1 / 15
    drive = np.stack([np.linspace(0.0, 4.2, 61), np.zeros(61)], -1)  # 4.2 m in 4 s, then 5 s still
    parked = np.concatenate([drive, np.repeat(drive[-1:], 75, 0)])
    f = trap_facts(parked, np.array([0.2, 0.0]), (8.0, 8.0), dt)
    assert f["parked"] and f["at_edge"] and f["outside"] and f["moved_last_m"] == 0.0
    assert f["path_m"] == pytest.approx(4.2) and (f["goal_start_m"], f["goal_end_m"]) == pytest.approx((0.2, 4.0))
    creep = np.stack([np.linspace(0.0, 0.3, 136), np.zeros(136)], -1)  # 0.3 m over 9 s: 0.13 m in 4 s
    f = trap_facts(creep, np.array([3.0, 0.0]), (8.0, 8.0), dt)
    assert not f["parked"] and not f["at_edge"] and f["moved_last_m"] == pytest.approx(0.3 * 60 / 135)
    out = tmp_path / "traps.json"
    assert main([str(run_dir), "--episodes", "2", "--max-steps", "20", "--json", str(out)]) == 0
    rep = json.loads(out.read_text())[str(run_dir)]
    assert rep["TR"] == 100.0 and len(rep["traps"]) == 2 and all(t["final_clearance_m"] >= 0 for t in rep["traps"])
    assert "| 2 | 0.0 / 0.0 / 100.0 | 2 |" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="does not exist"):
        main([str(tmp_path / "nowhere")])


def test_screen_tail_rule_and_on_a_run(run_dir, tmp_path, capsys):
    """scripts/screen_tail.py: the verdict needs every protocol's mean over runs at its bar; on a
    run it evaluates the newest checkpoint on both protocols and writes the tables, JSON, report."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    from screen_tail import main, verdict
    bars = {"table2-orig": 62.9, "table1": 69.4}
    over, ok = verdict({"table2-orig": [60.0, 66.0], "table1": [70.0, 68.8]}, bars)
    assert over == pytest.approx({"table2-orig": 63.0, "table1": 69.4}) and ok
    assert not verdict({"table2-orig": [60.0, 65.0], "table1": [90.0, 90.0]}, bars)[1]  # 62.5 < 62.9
    out = tmp_path / "screen"
    assert main([str(run_dir), "--last", "1", "--table2-orig-episodes", "1", "--table1-episodes", "2",
                 "--max-steps", "20", "--out", str(out)]) == 0
    rep = json.loads((out / "screen_s3.json").read_text())
    assert set(rep["run_means"]) == {"table2-orig", "table1"} and rep["passes"] is False  # 20 steps: no arrival
    assert rep["final_SR"] == {p: [v[-1]] for p, v in rep["per_checkpoint_SR"][str(run_dir)].items()}
    assert rep["final_bars"] == {"table2-orig": 64.0, "table1": 73.5} and rep["passes_final"] is False
    name = Path(run_dir).resolve().name
    doc = json.loads((out / f"tail_{name}_table1_s3.json").read_text())
    assert len(doc["results"]) == 1 and doc["results"][0]["trials"] == 2 and "--seed 3" in doc["command"]
    assert (out / f"tail_{name}_table2-orig_s3.txt").read_text().startswith("| Table II")
    assert "verdict: fails" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="asks for more"):
        main([str(run_dir), "--last", "99"])
    with pytest.raises(SystemExit, match="does not exist"):
        main([str(tmp_path / "nowhere")])
    with pytest.raises(SystemExit, match="--bar-table1"):
        main([str(run_dir), "--bar-table1", "120"])
    with pytest.raises(SystemExit, match="--final-bar-table1"):
        main([str(run_dir), "--final-bar-table1", "-1"])


def test_plot_convention_reads_passing_tables(tmp_path, capsys):
    """scripts/plot_convention.py: the rows of passing_side.py tables, the correlation of SR with
    |mean offset| (1 for points on a line), the figure; a missing table is a one-line error."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    from plot_convention import main, read_tables
    t = tmp_path / "p.txt"
    t.write_text("| checkpoint | SR % | passing to the left % | median abs offset (m) | mean offset (m) |\n"
                 "|---|---|---|---|---|\n| runs/a | 40.0 | 50 | 1.00 | +0.50 |\n"
                 "| runs/a/checkpoints/step_000000010 | 60.0 | 10 | 2.00 | -1.50 |\n"
                 "| runs/b | 80.0 | 90 | 2.50 | +2.50 | 85 | +1.20 |\n")  # the later columns (offset at 3 m)
    rows = read_tables([t])
    assert [r["SR"] for r in rows] == [40.0, 60.0, 80.0] and rows[1]["mean_offset_m"] == -1.5
    out = tmp_path / "f.png"
    assert main([str(t), "--out", str(out)]) == pytest.approx(1.0)
    assert out.stat().st_size > 10_000 and "corr" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="not a file"):
        read_tables([tmp_path / "missing.txt"])


def test_frontier_reads_evaluations_and_measures_the_trade(tmp_path, capsys):
    """scripts/frontier.py: the rows of lstp_jax.evaluate JSON files for one protocol, CR + TR per
    result, corr(CR, TR) (-1 for results on one iso-SR line), the figure and the JSON; files that are
    missing, not JSON or hold no result of the protocol are one-line errors."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    from frontier import main, read_results
    for name, (sr, cr, tr) in {"a": (60.0, 30.0, 10.0), "b": (60.0, 20.0, 20.0), "c": (60.0, 5.0, 35.0)}.items():
        res = [{"protocol": "table1", "policy": name, "policy_type": "lstp", "SR": sr, "CR": cr, "TR": tr, "trials": 100},
               {"protocol": "table2", "policy": name, "policy_type": "lstp", "SR": 1.0, "CR": 1.0, "TR": 98.0, "trials": 10}]
        (tmp_path / f"eval_{name}_table1.json").write_text(json.dumps({"results": res}))
    files = sorted(str(f) for f in tmp_path.glob("eval_*.json"))
    rows = read_results(files, "table1")
    assert [r["label"] for r in rows] == ["a:a", "b:b", "c:c"] and [r["failures"] for r in rows] == [40.0] * 3
    out = tmp_path / "f.png"
    s = main([*files, "--out", str(out), "--json", str(tmp_path / "s.json")])
    assert s["corr_CR_TR"] == pytest.approx(-1.0) and out.stat().st_size > 10_000
    assert json.loads((tmp_path / "s.json").read_text())["rows"][2]["TR"] == 35.0
    assert "CR + TR 40.0-40.0" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="not a file"):
        read_results([tmp_path / "missing.json"], "table1")
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(SystemExit, match="not valid JSON"):
        read_results([tmp_path / "bad.json"], "table1")
    with pytest.raises(SystemExit, match="no table2-orig result"):
        read_results(files, "table2-orig")


def test_finals_table_rows_columns_mean_and_errors(tmp_path, capsys):
    """scripts/finals_table.py: one row per run folder, protocols in the log's order, the mean and SR
    range over the rows (hand-made reports, closed form), and one-line errors for a missing file, a
    file that is not a report and a policy measured twice on one protocol."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    from finals_table import main, row_label
    cells = {("r0", "table1"): (60.0, 30.0, 10.0), ("r1", "table1"): (70.0, 20.0, 10.0),
             ("r0", "table1-orig"): (99.0, 1.0, 0.0)}
    for (run, proto), (sr, cr, tr) in cells.items():
        res = {"protocol": proto, "policy": "LSTP-Net", "path": f"runs/{run}/checkpoints/step_000000010",
               "SR": sr, "CR": cr, "TR": tr, "trials": 100}
        (tmp_path / f"eval_{run}_{proto}.json").write_text(json.dumps({"protocol": proto, "results": [res]}))
    orca = {"protocol": "table1", "policy": "NH-ORCA", "path": None, "SR": 50.0, "CR": 50.0, "TR": 0.0, "trials": 100}
    (tmp_path / "eval_orca_table1.json").write_text(json.dumps({"protocol": "table1", "results": [orca]}))
    assert row_label({"path": "checkpoints/lstp", "policy": "x"}) == "lstp" and row_label(orca) == "NH-ORCA"
    files = sorted(str(f) for f in tmp_path.glob("eval_*.json"))
    assert main([*files, "--mean", "--json", str(tmp_path / "t.json")]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "| policy | `table1` SR / CR / TR % | `table1-orig` SR / CR / TR % |"
    assert "| `r0` | 60.0 / 30.0 / 10.0 | 99.0 / 1.0 / 0.0 |" in out and "| `NH-ORCA` | 50.0 / 50.0 / 0.0 | - |" in out
    assert out[-2] == "| mean | 60.0 / 33.3 / 6.7 | 99.0 / 1.0 / 0.0 |" and out[-1] == "| SR range | 50.0-70.0 | 99.0-99.0 |"
    saved = json.loads((tmp_path / "t.json").read_text())
    assert saved["mean"]["table1"]["rows"] == 3 and saved["rows"]["r1"]["table1"]["SR"] == 70.0
    # with the reports' Wilson intervals (where a report has them)
    res = {"protocol": "table2", "policy": "x", "path": "runs/r2/checkpoints/step_000000001", "SR": 50.0, "CR": 25.0,
           "TR": 25.0, "trials": 100, "SR_ci": [40.4, 59.6], "CR_ci": [17.6, 34.3], "TR_ci": [17.6, 34.3]}
    (tmp_path / "ci.json").write_text(json.dumps({"results": [res]}))
    assert main([str(tmp_path / "ci.json"), "--intervals"]) == 0
    assert "| `r2` | 50.0 [40.4, 59.6] / 25.0 [17.6, 34.3] / 25.0 [17.6, 34.3] |" in capsys.readouterr().out
    assert main([str(tmp_path / "missing.json")]) == 2 and "no such file" in capsys.readouterr().err
    (tmp_path / "bad.json").write_text("{")
    assert main([str(tmp_path / "bad.json")]) == 2 and "not an lstp_jax.evaluate --json report" in capsys.readouterr().err
    assert main([files[0], files[0]]) == 2 and "already in" in capsys.readouterr().err
