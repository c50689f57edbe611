"""The planner expert (lstp_jax.expert) and behaviour cloning + DAgger (lstp_jax.imitation), at a
small scale: a few scenes, a few hundred samples, a tiny network."""
from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lstp_jax import checkpoint as ckpt_mod
from lstp_jax import expert as ex
from lstp_jax import imitation as im
from lstp_jax.dynamics import action_from_command
from lstp_jax.networks import init_params, make_network

SMALL = dict(net_hidden=8, stages=("single-5", "single-30"), iterations=2, episodes=4, rollout_steps=100,
             updates=40, batch_size=64, no_progress=True)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bc") / "run"
    cfg = im.ImitationConfig(out=str(out), **SMALL)
    im.imitate(cfg)
    return cfg, out


def test_expert_reaches_the_goal_of_feasible_single30_scenes():
    cfg = ex.control_config("single-30")  # 15 Hz, the lstp-nav recipe's env
    scenes = ex.sample_scenes(cfg, jax.random.PRNGKey(0), 4)
    fields = ex.plan_fields(scenes, cfg)
    r = ex.run_expert(cfg, scenes, fields, jax.random.PRNGKey(1), 500)
    feas = ex.reference_feasible(scenes, cfg, res=0.04)  # the planner of lstp_jax.feasibility, on its own grid
    assert feas.sum() >= 3
    assert r["arrived"][feas].all(), (r, feas)
    assert not r["collided"].any()
    assert np.array_equal(np.asarray(fields.feasible), feas)


def test_field_is_zero_at_the_goal_and_grows_with_the_path():
    cfg = ex.control_config("single-5")
    scenes = ex.sample_scenes(cfg, jax.random.PRNGKey(3), 1)
    f = ex.plan_field(jax.tree.map(lambda x: x[0], scenes.obstacles), scenes.start_pos[0], scenes.goal[0], cfg)
    g, s = scenes.goal[0, 0], scenes.start_pos[0, 0]
    at = lambda p: float(ex.field_value(f.cost[0], f.origin, f.res, jnp.asarray(p)))
    assert at(g) < 3 * float(f.res) * (1 + ex.ExpertConfig().clearance_weight)  # a cell or two
    assert at(s) >= 0.95 * float(jnp.linalg.norm(s - g))  # at least the straight line
    assert np.isfinite(np.asarray(f.cost)).all()


def test_mc_returns():
    r = np.array([[1.0], [0.0], [2.0], [0.0]])
    np.testing.assert_allclose(im.mc_returns(r, 0.5)[:, 0], [1.5, 1.0, 2.0, 0.0])


def test_regression_loss_falls(run):
    _, out = run
    rows = (out / "metrics.csv").read_text().strip().splitlines()
    assert len(rows) == 3  # header + 2 iterations
    hist = ckpt_mod.read_meta(ckpt_mod.latest(out))["history"]
    assert hist[0]["beta"] == 1.0 and hist[1]["beta"] == 0.5
    assert hist[0]["loss_actor"] < 0.7 * hist[0]["loss_start"]
    assert hist[-1]["dataset"] == hist[0]["samples"] + hist[1]["samples"]


def test_labels_are_the_expert_commands_in_action_space(run):
    cfg = run[0]  # the run's shapes: its compiled rollout is in the persistent cache
    env_cfg = cfg.env_config(cfg.stages[-1])
    net = make_network("lstp", **cfg.net_kwargs())
    params = init_params(net, jax.random.PRNGKey(0))
    scenes = im.draw_scenes(cfg, jax.random.PRNGKey(1), cfg.episodes)
    fields = ex.plan_fields(scenes, env_cfg, cfg.expert)
    rec = im.make_collector(cfg, net, env_cfg)(params, scenes, fields, 1.0, jax.random.PRNGKey(2))
    rb = env_cfg.robot
    act = rec["active"]
    assert act.sum() > 50
    np.testing.assert_allclose(rec["label"], np.asarray(action_from_command(
        jnp.asarray(rec["cmd_expert"]), rb.v_max, rb.w_max, eps=cfg.label_eps)), rtol=1e-6, atol=1e-6)
    assert np.abs(rec["label"]).max() <= np.arctanh(1 - cfg.label_eps) + 1e-5
    # beta = 1: the expert drove every active step, and the recorded expert command is the expert's at that pose
    assert rec["expert"][act].all()
    np.testing.assert_allclose(rec["cmd"][act], rec["cmd_expert"][act], atol=1e-6)
    # ... at the pose it was recorded at (recomputed one by one: the carrot's argmin over directions may
    # break a near-tie the other way than the batched rollout did, so most, not all, agree to the last bits)
    same, n = 0, 0
    one = jax.jit(ex.expert_command, static_argnames=("robot", "arrival_radius", "ecfg"))
    for t in (0, 10, 30, 60):
        for e in range(cfg.episodes):
            if not act[t, e, 0]:
                continue
            f = jax.tree.map(lambda x: x[e], fields)
            cmd = one(f, jnp.asarray(rec["pos"][t, e]), jnp.asarray(rec["yaw"][t, e]), scenes.goal[e],
                      jax.tree.map(lambda x: x[e], scenes.obstacles), robot=rb, arrival_radius=env_cfg.reward.arrival_radius,
                      ecfg=cfg.expert)
            n += 1
            same += bool(np.allclose(np.asarray(cmd), rec["cmd_expert"][t, e], atol=1e-4))
    assert n >= 8 and same >= 0.75 * n, (same, n)
    # the same key gives the same rollout
    rec2 = im.make_collector(cfg, net, env_cfg)(params, scenes, fields, 1.0, jax.random.PRNGKey(2))
    np.testing.assert_array_equal(rec["label"], rec2["label"])
    s = im.to_samples(rec, 0.99)
    assert len(s["label"]) == act.sum() and s["scans"].shape[1:] == (5, 130)


def test_checkpoint_loads_and_init_params_accepts_it(run):
    cfg, out = run
    pol = ckpt_mod.load(out)
    assert pol.policy == "lstp" and pol.meta["update"] == cfg.iterations
    assert pol.config.robot.dt == pytest.approx(1 / 15) and pol.config.episode.max_steps == 625
    assert pol.net_kwargs == cfg.net_kwargs()
    ref = init_params(pol.network(), jax.random.PRNGKey(0))
    assert jax.tree.structure(ref) == jax.tree.structure(pol.params)
    assert all(a.shape == b.shape for a, b in zip(jax.tree.leaves(ref), jax.tree.leaves(pol.params)))
    from lstp_jax.policies import resolve_policy
    assert resolve_policy(str(out)).kind == "lstp"
    # python -m lstp_jax.train --recipe lstp-nav-ppo --init-params RUN: the warm-start check of train
    from lstp_jax import train
    tc = dataclasses.replace(train.TrainConfig(), **train.RECIPES["lstp-nav-ppo"], net_hidden=cfg.net_hidden,
                             init_params=str(out))
    got = train._warm_start_policy(tc, SimpleNamespace(net_kwargs=tc.net_kwargs(tc.preset)))
    assert got.path == ckpt_mod.latest(out)
    with pytest.raises(ValueError, match="differs"):
        bad = dataclasses.replace(tc, net_hidden=16)
        train._warm_start_policy(bad, SimpleNamespace(net_kwargs=bad.net_kwargs(bad.preset)))
    assert json.loads((out / "imitation.json").read_text())["net_hidden"] == cfg.net_hidden


def test_refuses_an_existing_run_and_bad_values(run, capsys):
    _, out = run
    assert im.main(["--out", str(out), "--no-progress"]) == 2
    assert "--overwrite" in capsys.readouterr().err
    for args, flag in ((["--iterations", "0"], "--iterations"), (["--stages", "multi-10"], "--stages"),
                       (["--beta0", "1.5"], "--beta0"), (["--rollout-steps", "700"], "--rollout-steps"),
                       (["--expert.res", "0"], "--expert.res"), (["--net-hidden", "6"], "--net-hidden")):
        assert im.main(["--out", str(out) + "-x", *args]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error:") and flag in err, err
    assert not (out.parent / (out.name + "-x")).exists()
    with pytest.raises(SystemExit) as e:
        im.main(["--iterations", "two"])
    assert e.value.code == 2


def test_train_dagger_warm_start_clones_then_trains_and_resumes(run, tmp_path, monkeypatch):
    """``--warm-start dagger`` (recipe lstp-nav): train hands lstp_jax.imitation the run's
    settings, the clone lands in OUT/imitation, PPO starts from its checkpoint, a resume does not
    clone again, and the flag refuses --init-params. (The module's imitation run stands in for the
    clone, so the imitation is not compiled twice.)"""
    from lstp_jax import train
    bc_cfg, bc_out = run
    calls = []

    def fake_imitate(cfg, command=None, progress_fn=None):
        calls.append(cfg)
        shutil.copytree(bc_out, cfg.out)
        return Path(cfg.out)

    monkeypatch.setattr(im, "imitate", fake_imitate)
    out = tmp_path / "run"
    small = dict(net_hidden=bc_cfg.net_hidden, stages=("single-5", "single-30", "multi-10"), num_envs=2,
                 num_envs_multi=1, total_steps=16, dagger_iterations=3, dagger_episodes=5, dagger_updates=7,
                 ppo=train.PPOConfig(rollout_len=8, minibatches=2, epochs=1, ent_coef=0.0),
                 out=str(out), seed=4, progress=False, tensorboard=False,
                 range_encoding="linear", stall_input=False)  # the stand-in clone's network (the recipe's: log, clock)
    tc = dataclasses.replace(train.TrainConfig(), **{**train.RECIPES["lstp-nav"], **small})
    assert tc.warm_start == "dagger" and tc.dagger_stages() == ("single-5", "single-30")
    train.train(tc)
    (got,) = calls
    assert got.out == str(out / "imitation") and got.stages == ("single-5", "single-30") and got.seed == 4
    assert (got.iterations, got.episodes, got.updates) == (3, 5, 7) and got.net_hidden == bc_cfg.net_hidden
    assert got.control_hz == tc.control_hz == 15.0 and got.max_steps == tc.max_steps and got.policy == "lstp"
    cloned = ckpt_mod.latest(out / "imitation")
    assert f"warm start from {cloned}" in (out / "curriculum.log").read_text()
    saved = json.loads((out / "config.json").read_text())["train"]
    assert saved["warm_start"] == "dagger" and saved["init_params"] is None
    train.train(dataclasses.replace(tc, resume=str(out), total_steps=32))
    assert ckpt_mod.read_meta(ckpt_mod.latest(out))["agent_steps"] == 32 and len(calls) == 1  # not cloned again
    with pytest.raises(train.RunExistsError, match="imitation"):
        train.train(tc)  # a fresh run into it is refused
    with pytest.raises(ValueError, match="--init-params"):
        dataclasses.replace(tc, init_params=str(cloned)).validate()
    with pytest.raises(ValueError, match="single-robot"):
        dataclasses.replace(tc, stages=("multi-10",), preset="multi-10").validate()
    # shipping the run names the clone as its warm start and keeps the clone's records beside its own
    import sys
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    from ship_checkpoint import ship
    dest = ship(out, tmp_path / "ship")
    text = (dest / "TRAINING.md").read_text()
    clone_steps = ckpt_mod.read_meta(cloned)["agent_steps"]
    assert f"{cloned} at update {ckpt_mod.read_meta(cloned)['update']}" in text and f"{32 + clone_steps:,} agent-steps" in text
    assert (dest / "warm_start_imitation_metrics.csv").is_file() and "scan encoding" not in text  # linear here


def _swap_scene(cfg, n=8, radius=3.0):
    from lstp_jax.types import Obstacles, Scene
    ang = 2 * np.pi * np.arange(n) / n
    pos0 = (radius * np.stack([np.cos(ang), np.sin(ang)], 1)).astype(np.float32)
    z = jnp.zeros((1, 1))
    obs = Obstacles(shape=jnp.zeros((1, 1), jnp.int32), pos=jnp.zeros((1, 1, 2)), yaw=z, half=jnp.zeros((1, 1, 2)),
                    radius=z, valid=jnp.zeros((1, 1), bool))
    return Scene(obstacles=obs, start_pos=jnp.asarray(pos0)[None], start_yaw=jnp.asarray(ang + np.pi, jnp.float32)[None],
                 goal=jnp.asarray(-pos0)[None], pool=jnp.zeros((1, cfg.world.pool_size, 2)),
                 pool_valid=jnp.zeros((1, cfg.world.pool_size), bool), ok=jnp.ones(1, bool))


def test_social_expert_passes_robots_on_the_right_where_the_single_robot_expert_collides():
    """--expert.robots orca: eight robots swapping across a circle of 3 m in an empty arena all
    arrive without a collision, every one passing the centre on its right (a roundabout); the
    single-robot expert (robots ignore) drives them straight into each other (the control)."""
    from lstp_jax.config import Config, WorldConfig
    cfg = Config(name="swap-8", world=WorldConfig(arena=(8.0, 8.0), num_agents=8, num_obstacles=1)).without_noise()
    cfg = cfg.override(robot={"dt": 1 / 15})
    scenes = _swap_scene(cfg)
    fields = ex.plan_fields(scenes, cfg)
    social = ex.ExpertConfig(robots="orca")
    r = ex.run_expert(cfg, scenes, fields, jax.random.PRNGKey(0), 300, social)
    assert r["arrived"].all() and not r["collided"].any()
    ign = ex.run_expert(cfg, scenes, fields, jax.random.PRNGKey(0), 300, ex.ExpertConfig())
    assert ign["collided"].sum() >= 4
    # the side: replay the social expert and take each robot's signed offset from its start-goal line
    # where it passes closest to the centre (< 0: to the right of its direction of travel)
    from lstp_jax.env import NavEnv
    env = NavEnv(cfg.eval_mode())
    act = ex.make_expert(cfg, social)
    state, _ = jax.vmap(env.reset_to)(jax.random.split(jax.random.PRNGKey(0), 1), scenes)
    step = jax.jit(lambda s, k: env.batch_step_command(k, s, act(fields, s))[0])
    path = []
    for t in range(300):
        state = step(state, jax.random.PRNGKey(t))
        path.append(np.asarray(state.pos[0]))
    path = np.stack(path)  # (T, A, 2)
    start, goal = np.asarray(scenes.start_pos[0]), np.asarray(scenes.goal[0])
    u = (goal - start) / np.linalg.norm(goal - start, axis=1, keepdims=True)
    closest = path[np.argmin(np.linalg.norm(path, axis=2), axis=0), np.arange(8)]
    offset = u[:, 0] * (closest - start)[:, 1] - u[:, 1] * (closest - start)[:, 0]
    assert (offset < -0.1).all(), offset
    with pytest.raises(ValueError, match="--expert.robots"):
        ex.ExpertConfig(robots="avoid").validate()


def test_multi_stage_adds_every_robots_labels(tmp_path):
    """--multi-stage: one 10-robot scene per iteration on top of the single-robot ones, every active
    robot-step a sample (the same single-robot samples as without it); it needs --expert.robots orca."""
    base = {**SMALL, "iterations": 1, "episodes": 2, "rollout_steps": 20, "updates": 5}
    alone = im.ImitationConfig(out=str(tmp_path / "a"), **base)
    im.imitate(alone)
    multi = im.ImitationConfig(out=str(tmp_path / "m"), **base, multi_stage="multi-10-swap", multi_episodes=1,
                               expert=ex.ExpertConfig(robots="orca"))
    im.imitate(multi)
    read = lambda p: [dict(r) for r in __import__("csv").DictReader(open(p / "metrics.csv"))]  # noqa: E731
    a, m = read(tmp_path / "a")[0], read(tmp_path / "m")[0]
    extra = int(m["samples"]) - int(a["samples"])
    assert 10 * 15 <= extra <= 10 * 20 and int(m["episodes"]) == 3
    with pytest.raises(ValueError, match="--expert.robots"):
        dataclasses.replace(multi, expert=ex.ExpertConfig()).validate()
    with pytest.raises(ValueError, match="--multi-stage"):
        dataclasses.replace(multi, multi_stage="single-30").validate()


def test_train_dagger_multi_episodes_reaches_the_imitation_config():
    from lstp_jax.train import RECIPES, TrainConfig
    tc = dataclasses.replace(TrainConfig(), **RECIPES["lstp-nav"], dagger_multi_episodes=8).validate()
    ic = tc.imitation_config("x").validate()
    assert (ic.multi_stage, ic.multi_episodes, ic.expert.robots) == ("multi-10-swap-r8", 8, "orca")  # the last stage (attempt 44)
    assert ic.stages == ("single-5", "single-15", "single-30")
    plain = dataclasses.replace(TrainConfig(), **RECIPES["lstp-nav"]).imitation_config("x")
    assert plain.multi_stage is None and plain.expert.robots == "ignore"  # the recipe's clone is unchanged
    assert plain.stall_input is True and plain.range_encoding == "log"  # and reads what PPO's network reads
    with pytest.raises(ValueError, match="--dagger-multi-episodes"):
        dataclasses.replace(tc, stages=("single-5", "single-30"), preset="single-5").validate()


def test_stall_input_clone_records_and_reads_five_state_entries(tmp_path):
    """The warm start of a ``--stall-input`` run: its DAgger data carry the stall clock as the fifth
    state entry (seconds, >= 0, and > 0 somewhere) and the clone's checkpoint network reads five."""
    cfg = im.ImitationConfig(out=str(tmp_path / "bc"), **{**SMALL, "iterations": 1, "updates": 5}, stall_input=True)
    im.imitate(cfg)
    lp = ckpt_mod.load(tmp_path / "bc")
    assert lp.net_kwargs.get("stall_input") is True
    assert np.shape(lp.params["params"]["state_enc"]["kernel"])[0] == 5
    net = make_network(cfg.policy, **cfg.net_kwargs())
    env_cfg = cfg.env_config(cfg.stages[0])
    collect = im.make_collector(cfg, net, env_cfg)
    scenes = ex.sample_scenes(env_cfg, jax.random.PRNGKey(3), 2)
    fields = ex.plan_fields(scenes, env_cfg, cfg.expert)
    rec = collect(lp.params, scenes, fields, 0.0, jax.random.PRNGKey(4))
    st = np.asarray(rec["state"])
    assert st.shape[-1] == 5 and (st[..., 4] >= 0).all() and (st[..., 4] > 0).any()
