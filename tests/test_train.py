"""The training command: resume equivalence, data parallelism, errors, checkpoint loading."""
import dataclasses
import json
import os
import subprocess
import sys
import textwrap

import chex
import jax
import numpy as np
import pytest

from lstp_jax import checkpoint, geodesic
from lstp_jax.ppo import PPOConfig
from lstp_jax.train import TrainConfig, main, train

TINY = dict(preset="single-5", curriculum=False, net_hidden=8, num_envs=2, max_steps=30, checkpoint_every=1,
            ppo=PPOConfig(rollout_len=8, minibatches=2, epochs=1), progress=False, tensorboard=False)


class Killed(Exception):
    pass


def test_resume_equals_uninterrupted(tmp_path):
    steps = 4 * 16  # 4 updates of 8 steps x 2 envs
    full = train(TrainConfig(**TINY, total_steps=steps, out=str(tmp_path / "full")))

    def kill_at_3(row):
        if row["update"] == 3:
            raise Killed()  # a stop between chunks: update 3 is lost, checkpoint 2 is on disk

    with pytest.raises(Killed):
        train(TrainConfig(**TINY, total_steps=steps, out=str(tmp_path / "cut")), progress_fn=kill_at_3)
    assert checkpoint.latest(tmp_path / "cut").name == "step_000000002"
    resumed = train(TrainConfig(**TINY, total_steps=steps, resume=str(tmp_path / "cut")))
    a, b = checkpoint.load(full), checkpoint.load(resumed)
    assert a.meta["update"] == b.meta["update"] == 4 and a.meta["agent_steps"] == b.meta["agent_steps"] == steps
    chex.assert_trees_all_close(a.params, b.params, rtol=1e-6, atol=1e-7)
    ra = (tmp_path / "full" / "metrics.csv").read_text().splitlines()
    rb = (tmp_path / "cut" / "metrics.csv").read_text().splitlines()
    assert len(ra) == len(rb) == 5
    # identical losses row by row (the wall-clock columns differ)
    col = ra[0].split(",").index("loss")
    assert [r.split(",")[col] for r in ra[1:]] == [r.split(",")[col] for r in rb[1:]]


def test_checkpoint_load_and_errors(tmp_path):
    run = train(TrainConfig(**TINY, total_steps=16, out=str(tmp_path / "r")))
    lp = checkpoint.load(run)
    assert lp.policy == "lstp" and lp.meta["step"] == 16 and lp.config.world.num_agents == 1
    net = lp.network()
    mean, log_std, value = net.apply(lp.params, np.zeros((3, 5, 130), np.float32), np.zeros((3, 4), np.float32))
    assert mean.shape == (3, 2) and value.shape == (3,)
    assert (run / "config.json").is_file() and (run / "command.txt").is_file()
    with pytest.raises(checkpoint.CheckpointError, match="does not exist"):
        checkpoint.load(tmp_path / "nowhere")
    with pytest.raises(checkpoint.CheckpointError, match="no complete checkpoint"):
        checkpoint.load(tmp_path)
    ck = checkpoint.latest(run)
    checkpoint.meta_file(ck).write_text("{broken")
    with pytest.raises(checkpoint.CheckpointError, match="corrupt checkpoint"):
        checkpoint.load(ck)
    # a half-written checkpoint of the older layout (a kill during a save left it under .tmp-) is skipped
    (run / "checkpoints" / ".tmp-step_000000009-1").mkdir()
    assert checkpoint.latest(run).name.startswith("step_")


def test_bad_flags_give_clear_errors(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["--policy", "transformer"])
    with pytest.raises(SystemExit) as e:
        main(["--preset", "single-7", "--out", str(tmp_path / "x")])
    assert e.value.code == 2 and "--preset" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["--resume", str(tmp_path / "missing")])
    assert e.value.code == 2 and "no config.json" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["--control-hz", "-5", "--out", str(tmp_path / "y")])
    assert e.value.code == 2 and "--control-hz" in capsys.readouterr().err


def test_help_lists_fields(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    for flag in ("--policy", "--preset", "--total-steps", "--num-envs", "--seed", "--out", "--reward",
                 "--curriculum", "--resume", "--ppo.lr", "--control-hz"):
        assert flag in out


TWO_DEVICES = textwrap.dedent("""
    import os, sys, json
    os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
    import jax
    from lstp_jax.ppo import PPOConfig
    from lstp_jax.train import TrainConfig, train
    assert len(jax.devices()) == 2
    out = {}
    for n in (1, 2):
        rows = []
        train(TrainConfig(preset="single-5", curriculum=False, net_hidden=8, num_envs=4, max_steps=30,
                          ppo=PPOConfig(rollout_len=8, minibatches=2, epochs=1), progress=False, tensorboard=False,
                          total_steps=2 * 32, devices=n, compute_dtype="float32", out=sys.argv[1] + f"/d{n}"),
              progress_fn=rows.append)
        out[n] = [[r["loss"], r["loss/value"], r["loss/policy"], r["grad_norm"]] for r in rows]
    print(json.dumps(out))
""")


@pytest.mark.slow  # ~80 s: a subprocess with two host devices compiles the whole trainer again
def test_two_devices_match_one(tmp_path):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    res = subprocess.run([sys.executable, "-c", TWO_DEVICES, str(tmp_path)], capture_output=True, text=True,
                         env=env, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    out = json.loads(res.stdout.strip().splitlines()[-1])
    np.testing.assert_allclose(out["1"], out["2"], rtol=2e-4, atol=1e-5)


def test_warm_start_and_init_log_std(tmp_path):
    base = train(TrainConfig(**TINY, total_steps=16, out=str(tmp_path / "base")))
    src = checkpoint.load(base)
    # one update at a negligible learning rate: the warm run's parameters are the source's
    # (log-std replaced by --init-log-std)
    tiny = {**TINY, "ppo": PPOConfig(rollout_len=8, minibatches=2, epochs=1, lr=1e-12, kl_adaptive_lr=False)}
    warm = train(TrainConfig(**tiny, total_steps=16, out=str(tmp_path / "warm"), init_params=str(base),
                             init_log_std=-1.5))
    w = checkpoint.load(warm)
    for (path, x), y in zip(jax.tree_util.tree_leaves_with_path(w.params), jax.tree.leaves(src.params)):
        if "log_std" in jax.tree_util.keystr(path):
            np.testing.assert_allclose(x, -1.5, atol=1e-6)
        else:
            np.testing.assert_allclose(x, y, atol=1e-6)
    with pytest.raises(ValueError, match="differs from this run"):
        train(TrainConfig(**{**TINY, "net_hidden": 12}, total_steps=16, out=str(tmp_path / "bad"), init_params=str(base)))


def test_step_reward_hz_keeps_the_obstacle_penalty_per_second():
    """--step-reward-hz 60 at 15 Hz: 4 steps of 1/15 s cost what 16 steps of 1/60 s cost in
    the same scan; progress and event rewards are untouched; 0 leaves the per-step values."""
    from lstp_jax.reward import obstacle_reward
    rng = np.random.default_rng(3)
    z = rng.uniform(0.2, 4.0, (5, 130)).astype(np.float32)
    w = rng.uniform(-3, 3, 5).astype(np.float32)
    per_second = {}
    for hz, ref in ((60.0, 0.0), (15.0, 60.0), (15.0, 0.0)):
        c = TrainConfig(control_hz=hz, step_reward_hz=ref).validate().env_config("single-30")
        assert (c.reward.w_goal, c.reward.r_arrival, c.reward.r_collision) == (3.5, 2.0, -2.0)
        per_second[(hz, ref)] = np.asarray(obstacle_reward(z, w, c.lidar, c.reward)) * hz
    assert np.all(per_second[(60.0, 0.0)] < 0)
    np.testing.assert_allclose(per_second[(15.0, 60.0)], per_second[(60.0, 0.0)], rtol=1e-5)
    np.testing.assert_allclose(per_second[(15.0, 0.0)], per_second[(60.0, 0.0)] / 4, rtol=1e-5)
    with pytest.raises(ValueError, match="--step-reward-hz"):
        TrainConfig(step_reward_hz=-1.0).validate()


def test_every_reward_override_is_a_field_of_both_configs_and_reaches_the_env():
    from lstp_jax.config import RewardConfig
    from lstp_jax.train import REWARD_OVERRIDES
    reward_fields = {f.name: f for f in dataclasses.fields(RewardConfig)}
    train_fields = {f.name for f in dataclasses.fields(TrainConfig)}
    for k, what in REWARD_OVERRIDES.items():
        assert k in reward_fields and k in train_fields and what
        value = -7.0 if k == "r_collision" else 0.07
        rw = TrainConfig(**{k: value}).env_config("single-30").reward
        # set: it wins over the calibration (scaled by step_reward_hz where the field is per step)
        assert getattr(rw, k) != getattr(TrainConfig().env_config("single-30").reward, k)


def test_ship_a_selected_checkpoint_with_its_lineage(tmp_path):
    sys.path.insert(0, str(os.path.join(os.path.dirname(__file__), "..", "scripts")))
    from ship_checkpoint import ship
    base = train(TrainConfig(**TINY, total_steps=16, out=str(tmp_path / "base")), command="python -m lstp_jax.train A")
    warm = train(TrainConfig(**TINY, total_steps=48, keep_checkpoints=5, average_last=2, out=str(tmp_path / "warm"),
                             init_params=str(base), r_collision=-20.0), command="python -m lstp_jax.train B")
    dest = ship(warm, tmp_path / "ship", update=2)
    pol = checkpoint.load(dest)
    assert pol.meta["update"] == 2
    src = checkpoint.load(warm / "checkpoints" / "step_000000002")
    for x, y in zip(jax.tree.leaves(pol.params), jax.tree.leaves(src.params)):
        np.testing.assert_array_equal(x, y)
    text = (dest / "TRAINING.md").read_text()
    assert text.index("python -m lstp_jax.train A") < text.index("python -m lstp_jax.train B")
    assert "update 2," in text and "went on to update 3" in text and "in all" in text
    assert "collision price -20.0 (--r-collision)" in text and "--corridor-coef" not in text
    assert (dest / "warm_start_base_metrics.csv").is_file()
    # the shipped CSV stops at the shipped update (the run went on to 3)
    lines = (dest / "metrics.csv").read_text().splitlines()
    assert len(lines) == 3 and lines[-1].startswith("2,")
    # the learning-curve script joins the warm start's rows before the shipped run's
    from plot_learning_curves import joined, lineage, main as plot_main
    segs = lineage(dest)
    assert [name for name, _ in segs] == ["base", "ship"]
    m, joins = joined(segs)
    assert len(m["agent_steps"]) == 1 + 2 and np.all(np.diff(m["agent_steps"]) > 0) and joins == [16.0]
    assert plot_main([str(dest), "--out", str(tmp_path / "curves.png")]) == 0 and (tmp_path / "curves.png").is_file()
    assert plot_main([str(tmp_path / "nowhere"), "--out", str(tmp_path / "x.png")]) == 2
    with pytest.raises(SystemExit, match="does not exist"):
        ship(warm, tmp_path / "ship2", update=99)
    newest = ship(warm, tmp_path / "ship3")
    assert checkpoint.load(newest).meta["update"] == 3 and "went on" not in (newest / "TRAINING.md").read_text()
    # the weight average of the run's tail: the mean of the three checkpoints' parameters, loadable
    from average_checkpoints import main as avg_main
    assert avg_main([str(warm), str(tmp_path / "avg"), "--last", "3"]) == 0
    avg = checkpoint.load(tmp_path / "avg")
    srcs = [checkpoint.load(warm / "checkpoints" / f"step_00000000{u}").params for u in (1, 2, 3)]
    assert [a["update"] for a in avg.meta["averaged_from"]] == [1, 2, 3] and avg.meta["update"] == 3
    for x, *ys in zip(jax.tree.leaves(avg.params), *[jax.tree.leaves(p) for p in srcs]):
        np.testing.assert_allclose(x, np.mean(ys, 0), rtol=1e-6, atol=1e-7)
    assert not np.array_equal(jax.tree.leaves(avg.params)[0], jax.tree.leaves(srcs[-1])[0])
    with pytest.raises(SystemExit, match="--last 9: .* 3 complete checkpoint.*asks for more"):
        avg_main([str(warm), str(tmp_path / "avg2"), "--last", "9"])
    # --average-last 2: the run's end wrote the average of its last two checkpoints as OUT/average
    run_avg = checkpoint.load(warm / "average")
    assert [a["update"] for a in run_avg.meta["averaged_from"]] == [2, 3] and run_avg.meta["update"] == 3
    for x, *ys in zip(jax.tree.leaves(run_avg.params), *[jax.tree.leaves(p) for p in srcs[1:]]):
        np.testing.assert_allclose(x, np.mean(ys, 0), rtol=1e-6, atol=1e-7)
    with pytest.raises(ValueError, match="--keep-checkpoints = 1 is invalid.*--average-last \\(2\\)"):
        TrainConfig(**TINY, keep_checkpoints=1, average_last=2).validate()
    # sliding windows: the averages of updates (1, 2) and (2, 3), each in its own step folder
    assert avg_main([str(warm), str(tmp_path / "win"), "--last", "2", "--windows", "2"]) == 0
    wins = checkpoint.complete_checkpoints(tmp_path / "win")
    assert [checkpoint.load(w).meta["update"] for w in wins] == [2, 3]
    for w, pair in zip(wins, ((0, 1), (1, 2))):
        got = checkpoint.load(w)
        assert [a["update"] for a in got.meta["averaged_from"]] == [u + 1 for u in pair]
        for x, *ys in zip(jax.tree.leaves(got.params), *[jax.tree.leaves(srcs[i]) for i in pair]):
            np.testing.assert_allclose(x, np.mean(ys, 0), rtol=1e-6, atol=1e-7)
    with pytest.raises(SystemExit, match="3 checkpoint.* with 1 newer one.* asks for more"):
        avg_main([str(warm), str(tmp_path / "win2"), "--last", "3", "--windows", "2"])
    assert avg_main([str(warm), str(tmp_path / "win3"), "--windows", "0"]) == 2
    assert avg_main([str(tmp_path / "nowhere"), str(tmp_path / "avg3")]) == 2


# -- issue 16: a run folder holds one run; nothing lost, nothing silent --------------------------

TINY_FLAGS = ["--preset", "single-5", "--no-curriculum", "--net-hidden", "8", "--num-envs", "2", "--max-steps", "30",
              "--checkpoint-every", "1", "--ppo.rollout-len", "8", "--ppo.minibatches", "2", "--ppo.epochs", "1",
              "--no-progress", "--no-tensorboard", "--total-steps", "16"]


def _snapshot(folder):
    """{relative path: (size, mtime_ns, sha256)} of every file under ``folder``."""
    import hashlib
    from pathlib import Path
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns, hashlib.sha256(p.read_bytes()).hexdigest())
            for p in sorted(Path(folder).rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """A finished 1-update run (16 agent-steps); tests copy it before changing anything."""
    return train(TrainConfig(**TINY, total_steps=16, out=str(tmp_path_factory.mktemp("finished") / "r")))


def _copy(run, dest):
    import shutil
    shutil.copytree(run, dest)
    return dest


def test_learning_curves_put_every_run_on_one_stage_axis(tmp_path):
    """Two runs that list their stages differently share the stage axis: the same stage name gets
    the same height, and a stage the axis does not know yet is added once, with a label."""
    sys.path.insert(0, str(os.path.join(os.path.dirname(__file__), "..", "scripts")))
    from plot_learning_curves import STAGE_ORDER, with_stage_names
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps({"train": {"stages": ["single-30", "multi-10-swap"]}}))
    b.write_text(json.dumps({"train": {"stages": ["single-5", "my-stage", "multi-10-swap"]}}))
    ma = with_stage_names({"stage": np.array([0.0, 1.0])}, a)
    mb = with_stage_names({"stage": np.array([0.0, 1.0, 2.0])}, b)
    swap, mine = STAGE_ORDER.index("multi-10-swap"), STAGE_ORDER.index("my-stage")
    np.testing.assert_array_equal(ma["stage"], [STAGE_ORDER.index("single-30"), swap])
    np.testing.assert_array_equal(mb["stage"], [0, mine, swap])
    assert STAGE_ORDER.count("my-stage") == 1 and mine > swap
    with_stage_names({"stage": np.array([1.0])}, b)
    assert STAGE_ORDER.count("my-stage") == 1


def test_fresh_run_into_a_run_folder_is_refused_then_overwrite_starts_over(finished_run, tmp_path, capsys):
    from lstp_jax.train import RunExistsError
    run = _copy(finished_run, tmp_path / "r")
    (run / "notes.txt").write_text("mine")
    before = _snapshot(run)
    with pytest.raises(RunExistsError):
        train(TrainConfig(**TINY, total_steps=32, seed=1, out=str(run)))
    with pytest.raises(SystemExit) as e:
        main(TINY_FLAGS + ["--seed", "1", "--out", str(run)])
    err = capsys.readouterr().err
    assert e.value.code == 2 and len(err.strip().splitlines()) == 1
    assert str(run) in err and "--resume" in err and "--overwrite" in err and "Traceback" not in err
    assert _snapshot(run) == before
    # --resume and --overwrite together: refused, nothing touched
    with pytest.raises(SystemExit) as e:
        main(["--resume", str(run), "--overwrite"])
    assert e.value.code == 2 and "exclude each other" in capsys.readouterr().err
    assert _snapshot(run) == before
    # --overwrite: the old run's files are gone, the new run's alone remain (other files kept)
    main(TINY_FLAGS + ["--seed", "1", "--out", str(run), "--overwrite"])
    assert f"saved {run}" in capsys.readouterr().out.replace(str(run.absolute()), str(run))
    assert (run / "notes.txt").read_text() == "mine"
    assert [p.name for p in (run / "checkpoints").iterdir()] == ["step_000000001"]
    assert json.loads((run / "config.json").read_text())["train"]["seed"] == 1
    assert len((run / "metrics.csv").read_text().splitlines()) == 2
    assert len((run / "command.txt").read_text().splitlines()) == 1
    assert checkpoint.load(run).meta["train_config"]["seed"] == 1


def test_the_default_command_twice_is_refused_naming_overwrite(tmp_path, monkeypatch, capsys):
    """`python -m lstp_jax.train` (no arguments) into an existing runs/default refuses before any
    work, naming the commands that evaluate, continue or redo it."""
    import lstp_jax.train as tr
    monkeypatch.chdir(tmp_path)
    (tmp_path / "runs" / "default").mkdir(parents=True)
    (tmp_path / "runs" / "default" / "config.json").write_text("{}")

    def no_training(*a, **k):
        raise AssertionError("a training stage was built: the folder was not checked first")

    monkeypatch.setattr(tr, "_Stage", no_training)
    with pytest.raises(SystemExit) as e:
        main([])
    err = capsys.readouterr().err
    assert e.value.code == 2 and len(err.strip().splitlines()) == 1
    assert "runs/default" in err and "python -m lstp_jax.train --overwrite" in err and "--resume" in err
    assert (tmp_path / "runs" / "default" / "config.json").read_text() == "{}"
    # with --overwrite alone it is the embedded default again (not the spec's defaults)
    seen = {}

    def record(cfg, **k):
        seen["cfg"] = cfg
        return tmp_path

    monkeypatch.setattr(tr, "train", record)
    main(["--overwrite"])
    assert seen["cfg"].overwrite and seen["cfg"].control_hz == tr.DEMO["control_hz"]
    assert seen["cfg"].total_steps == tr.DEMO["total_steps"] and seen["cfg"].out == "runs/default"


def test_resume_of_a_finished_run_saves_nothing_and_cleans_a_partial_save(finished_run, tmp_path, capsys):
    run = _copy(finished_run, tmp_path / "r")
    orphan = run / "checkpoints" / ".tmp-step_000000002-999999999"  # a save killed half-way (no such pid)
    (orphan / "params").mkdir(parents=True)
    before = _snapshot(run)
    main(["--resume", str(run)])
    out = capsys.readouterr().out
    assert "nothing to do: the run is at 16 agent-steps" in out and "saved" not in out
    assert "removed" in out and not orphan.exists()
    assert _snapshot(run) == {k: v for k, v in before.items() if not k.startswith("checkpoints/.tmp-")}


@pytest.mark.parametrize("flag,value", [("--step-reward-hz", "60"), ("--reward-calibration", "calibrated"),
                                        ("--ppo.target-kl", "0.02")])
def test_resume_refuses_a_changed_non_schedule_field(finished_run, tmp_path, capsys, flag, value):
    """Every field outside train.RESUME_MAY_CHANGE is checked (the list is not hand-kept per field)."""
    run = _copy(finished_run, tmp_path / "r")
    before = _snapshot(run)
    with pytest.raises(SystemExit):
        main(["--resume", str(run), "--total-steps", "64", flag, value])
    err = capsys.readouterr().err
    name = flag.lstrip("-").split(".")[0].replace("-", "_")
    assert f"--{name.replace('_', '-')}" in err and "differs" in err and "Traceback" not in err
    assert _snapshot(run) == before


def test_flags_start_from_the_demo_recipe_unless_told(monkeypatch, tmp_path):
    """`--seed 1` alone is the demo with another seed (15 Hz, its step budget), not the spec's
    60 Hz; --recipe spec gives the TrainConfig defaults; an unknown recipe is refused."""
    import lstp_jax.train as T
    seen = []
    monkeypatch.setattr(T, "train", lambda cfg, **kw: seen.append(cfg))
    T.main(["--seed", "1", "--out", str(tmp_path / "a")])
    T.main(["--recipe", "spec", "--out", str(tmp_path / "b")])
    T.main(["--recipe", "lstp-nav", "--ppo.lr", "3e-4", "--out", str(tmp_path / "c")])
    demo, spec, rec = seen[:3]
    assert demo.control_hz == 15.0 and demo.total_steps == T.DEMO["total_steps"] and demo.seed == 1
    assert spec.control_hz == TrainConfig().control_hz == 60.0 and spec.total_steps == TrainConfig().total_steps
    assert rec.num_envs == 128 and rec.ppo.rollout_len == 32 and rec.ppo.lr == 3e-4 and rec.recipe == "lstp-nav"
    assert rec.warm_start == "dagger"  # attempt 18: the DAgger start is lstp-nav's; lstp-nav-ppo is pure PPO
    T.main(["--recipe", "lstp-nav-ppo", "--out", str(tmp_path / "d")])
    assert seen[-1].warm_start == "none" and seen[-1].recipe == "lstp-nav-ppo"
    assert dataclasses.replace(seen[-1], warm_start="dagger", recipe="lstp-nav", out=rec.out, ppo=rec.ppo,
                               range_encoding="log", stall_input=True, goal_progress="geodesic",
                               stages=rec.stages) == rec
    assert rec.stages[-1] == "multi-10-swap-r8" and seen[-1].stages[-1] == "multi-10-swap"
    # attempts 34's and 44's flags are the recipe's (their screenings passed): the same config without them
    T.main(["--recipe", "lstp-nav", "--out", str(tmp_path / "e")])
    T.main(["--recipe", "lstp-nav", "--ppo.lr", "1e-5", "--range-encoding", "log", "--stall-input", "--goal-progress",
            "geodesic", "--stages", "single-5", "single-15", "single-30", "multi-10-swap-r8", "--out", str(tmp_path / "e")])
    assert seen[-2] == seen[-1] and seen[-1].ppo.lr == 1e-5 and seen[-1].range_encoding == "log" and seen[-1].stall_input
    assert seen[-3].ppo.lr == PPOConfig().lr and seen[-3].range_encoding == "linear" and not seen[-3].stall_input  # lstp-nav-ppo
    assert seen[-3].goal_progress is None  # lstp-nav-ppo keeps the spec's progress measure
    with pytest.raises(SystemExit):
        T.main(["--recipe", "nope"])


def test_ablation_rows_change_one_setting_each(monkeypatch, capsys):
    """scripts/ablation.py: every row is the recipe with exactly the setting it names changed, each
    validates, and the table is computed against the recipe row of the same seed."""
    from pathlib import Path
    sys.path.insert(0, str(os.path.join(os.path.dirname(__file__), "..", "scripts")))
    import ablation as ab
    cfg = ab.AblationConfig(out="runs/x", total_steps=1000, seeds=(0, 1))
    ref = ab.row_config("recipe", cfg, 0)
    assert ref.recipe == "lstp-nav-ppo" and ref.stages == cfg.stages and ref.total_steps == 1000
    expect = {"constant-lr": {"ppo"}, "paper-reward": {"reward_calibration"}, "episode-signal": {"curriculum_signal"},
              "no-stagger": {"stagger_resets"}, "16-envs": {"num_envs", "ppo"}, "log-std-0": {"init_log_std"},
              "dagger": {"warm_start"}, "clearance-0.1": {"proximity_coef"}, "clearance-0.3": {"proximity_coef"},
              "collision-20": {"r_collision"}, "gamma-0.995": {"ppo"}, "corridor-0.1": {"corridor_coef"},
              "collision-20-time-0.05": {"r_collision", "time_coef"}}
    assert set(expect) | {"recipe"} == set(ab.ROWS)
    for name, fields in expect.items():
        c = ab.row_config(name, cfg, 0)
        diff = {f.name for f in dataclasses.fields(c) if getattr(c, f.name) != getattr(ref, f.name)} - {"out"}
        assert diff == fields, (name, diff)
    assert ab.row_config("constant-lr", cfg, 0).ppo.kl_adaptive_lr is False and ref.ppo.kl_adaptive_lr
    assert ab.row_config("16-envs", cfg, 1).ppo.rollout_len == 256 and ab.row_config("16-envs", cfg, 1).seed == 1
    assert ab.row_config("clearance-0.3", cfg, 0).env_config("single-30").reward.proximity_coef == pytest.approx(0.3)
    assert ab.row_config("collision-20", cfg, 0).env_config("single-30").reward.r_collision == -20.0
    assert ref.env_config("single-30").reward.r_collision == -10.0
    assert ab.row_config("gamma-0.995", cfg, 0).ppo.gamma == 0.995 and ref.ppo.gamma == 0.99
    warm = ab.row_config("recipe", dataclasses.replace(cfg, init_params="checkpoints/lstp", stages=("multi-10-swap",)), 0)
    assert (warm.init_params, warm.stages, warm.preset) == ("checkpoints/lstp", ("multi-10-swap",), "multi-10-swap")
    with pytest.raises(ValueError, match="unknown"):
        ab.AblationConfig(rows=("nope",)).validate()

    fake = {"recipe": 60.0, "paper-reward": 45.0}  # percentages, as metrics.summarize gives them
    monkeypatch.setattr(ab, "train_row", lambda tc: (Path(tc.out), 1.0))
    monkeypatch.setattr(ab.checkpoint, "latest", lambda run: run)
    monkeypatch.setattr(ab.checkpoint, "read_meta", lambda ck: {"agent_steps": 1000, "stage": "single-30", "wall_s": 9})
    monkeypatch.setattr(ab, "final_rolling_sr", lambda run: 0.5)
    import lstp_jax.evaluate as ev_mod
    monkeypatch.setattr(ev_mod, "evaluate_policy", lambda run, *a, **k: {
        "trials": 200, "SR": fake[Path(run).name.rsplit("-s", 1)[0]], "CR": 10.0, "TR": 0.0})
    doc = ab.run(dataclasses.replace(cfg, rows=("paper-reward",), seeds=(0,)))
    assert [r["row"] for r in doc["rows"]] == ["recipe", "paper-reward"]
    assert doc["rows"][1]["dSR_points"] == pytest.approx(-15.0) and doc["rows"][0]["dSR_points"] == 0
    assert 38.0 < doc["rows"][1]["SR_lo"] < 45.0 < doc["rows"][1]["SR_hi"] < 52.0  # Wilson, 90 of 200
    assert "| paper-reward |" in ab.markdown(doc) and "-15.0" in ab.markdown(doc)


def test_stall_input_trains_evaluates_exports_and_runs_in_pybullet(tmp_path):
    """``--stall-input``: the run's network reads five state entries, the checkpoint records it, the
    DAgger warm start's network gets it, evaluation and PyBullet rebuild and run it, and export
    writes it into policy.json for the numpy runtime (``test_export`` checks the runtime)."""
    from lstp_jax.evaluate import evaluate_policy
    run = train(TrainConfig(**TINY, total_steps=32, stall_input=True, out=str(tmp_path / "stall")))
    lp = checkpoint.load(run)
    assert lp.net_kwargs.get("stall_input") is True
    assert np.shape(lp.params["params"]["state_enc"]["kernel"])[0] == 5
    assert TrainConfig(stall_input=True).imitation_config("unused").net_kwargs()["stall_input"] is True
    assert "stall_input" not in TrainConfig().net_kwargs("single-30")
    r = evaluate_policy(str(run), "table1", 2, 3, with_records=False)
    assert r["trials"] == 2 and r["SR"] + r["CR"] + r["TR"] == pytest.approx(100.0)
    import json
    from export import export_policy
    d = export_policy(lp.policy, lp.params, lp.config, tmp_path / "exp", net_kwargs=lp.net_kwargs)
    assert json.loads((d / "policy.json").read_text())["normalisation"]["stall_input"] is True
    pytest.importorskip("pybullet")
    from lstp_jax.policies import resolve_policy
    from pybullet_check.eval import StallActor, make_bullet_actor
    actor = make_bullet_actor(resolve_policy(str(run)), lp.config)
    assert isinstance(actor, StallActor)
    f, b = lp.config.lidar.frames, lp.config.lidar.beam_count
    z2 = np.zeros((1, 2), np.float32)
    from lstp_jax.types import Obstacles
    obs = Obstacles(shape=np.zeros(1, np.int32), pos=np.zeros((1, 2), np.float32), yaw=np.zeros(1, np.float32),
                    half=np.zeros((1, 2), np.float32), radius=np.zeros(1, np.float32), valid=np.zeros(1, bool))
    cmd = actor(np.full((1, f, b), 4.0, np.float32), z2, z2, np.zeros(1, np.float32), z2,
                np.ones((1, 2), np.float32), np.ones(1, bool), obs, np.array([3.0], np.float32))
    assert np.shape(cmd) == (1, 2) and np.all(np.isfinite(np.asarray(cmd)))


@pytest.mark.parametrize("layout", [0, 1], ids=["before-geodesic", "before-stall-clock"])
def test_a_run_saved_in_an_older_layout_resumes_with_fresh_added_fields(tmp_path, layout):
    """A runner checkpoint in the layout before the geodesic fields (``EnvState.geo_*``, session 27)
    or before the stall clock too (``EnvState.best_dist`` / ``stall``, ``Observation.stall``: every run
    saved before session 23) restores, checksum checked, with the added fields as at a fresh start
    (no field yet, the clock restarted), and ``--resume`` trains on from it (``runs/a32-s3``, saved
    by the code before the clock, restored the same way)."""
    import jax.numpy as jnp
    from lstp_jax.train import _Stage
    cfg = TrainConfig(**TINY, total_steps=32, out=str(tmp_path / "old"))
    run = train(cfg)
    ck = checkpoint.latest(run)
    target = _Stage(cfg, cfg.preset).trainer.init(jax.random.PRNGKey(0))
    runner = checkpoint.restore_runner(ck, target)
    drop_state, drop_obs = checkpoint.LEGACY_LAYOUTS[layout]
    legacy = checkpoint._legacy_layout(runner, drop_state, drop_obs)
    assert not any(hasattr(legacy.env_state, k) for k in drop_state)
    assert hasattr(legacy.obs, "stall") == (layout == 0)
    assert len(jax.tree.leaves(legacy)) == len(jax.tree.leaves(runner)) - len(drop_state) - len(drop_obs)
    meta = {k: v for k, v in checkpoint.read_meta(ck).items() if not k.endswith("_sha256")}
    checkpoint.save(run, meta["update"], checkpoint.load(run).params, legacy, meta, keep=0)
    back = checkpoint.restore_runner(checkpoint.latest(run), target)
    if layout == 1:
        np.testing.assert_array_equal(back.env_state.best_dist, runner.env_state.dist)
        np.testing.assert_array_equal(back.env_state.stall, jnp.zeros_like(runner.env_state.stall))
        np.testing.assert_array_equal(back.obs.stall, jnp.zeros_like(runner.obs.stall))
    else:  # the clock kept
        np.testing.assert_array_equal(back.env_state.stall, runner.env_state.stall)
    assert back.obs.stall.dtype == runner.obs.stall.dtype and back.env_state.stall.dtype == runner.env_state.stall.dtype
    assert np.all(back.env_state.geo_goal == geodesic.NO_GOAL)
    assert back.env_state.geo_field.shape == runner.env_state.geo_field.shape
    assert jax.tree.structure(back) == jax.tree.structure(runner)
    chex.assert_trees_all_equal(back.params, runner.params)
    chex.assert_trees_all_equal(back.env_state.pos, runner.env_state.pos)
    resumed = train(TrainConfig(**TINY, total_steps=48, resume=str(run)))
    assert checkpoint.load(resumed).meta["agent_steps"] == 48


def test_final_kl_anneal_schedule_and_run(tmp_path):
    """--final-kl-anneal: the KL target is the spec's until the last fraction of the budget, then falls
    linearly to --final-kl-scale times it; a branch resumed with it repeats its run until the anneal
    starts and logs the target (that the compiled rule follows it: test_teacher's kl_scale test)."""
    from lstp_jax.train import kl_scale_at
    cfg = TrainConfig(total_steps=1000, final_kl_anneal=0.2, final_kl_scale=0.1)
    assert [kl_scale_at(cfg, s) for s in (0, 799, 800)] == [1.0, 1.0, 1.0]
    assert kl_scale_at(cfg, 900) == pytest.approx(0.55) and kl_scale_at(cfg, 1000) == pytest.approx(0.1)
    assert kl_scale_at(cfg, 5000) == pytest.approx(0.1) and kl_scale_at(TrainConfig(total_steps=1000), 990) == 1.0
    with pytest.raises(ValueError, match="final-kl-anneal"):
        TrainConfig(final_kl_anneal=1.5).validate()
    with pytest.raises(ValueError, match="final-kl-scale"):
        TrainConfig(final_kl_scale=0.0).validate()
    # a run without the anneal, branched at update 3 (scripts/branch_run.py) and resumed with it: the
    # branch repeats the run until the anneal starts (update 4 starts at 48 of 96 agent-steps), logs the
    # target (the constant before), and then anneals it
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "scripts"))
    from branch_run import branch
    steps = 6 * 16
    orig = train(TrainConfig(**TINY, total_steps=steps, keep_checkpoints=0, out=str(tmp_path / "orig")))
    assert "target_kl" not in (orig / "metrics.csv").read_text().splitlines()[0].split(",")
    ck = branch(orig, tmp_path / "br", at_steps=50)
    assert ck.name == "step_000000003"
    with pytest.raises(FileExistsError):
        branch(orig, tmp_path / "br", at_steps=50)
    br = train(TrainConfig(**TINY, total_steps=steps, final_kl_anneal=0.5, final_kl_scale=0.1,
                           resume=str(tmp_path / "br")))
    head, *rows = [r.split(",") for r in (br / "metrics.csv").read_text().splitlines()]
    o_head, *o_rows = [r.split(",") for r in (orig / "metrics.csv").read_text().splitlines()]
    tk = [float(r[head.index("target_kl")]) for r in rows]
    target = TINY["ppo"].target_kl
    assert tk[:4] == pytest.approx([target] * 4) and tk[4:] == pytest.approx([target * (1 - 0.9 * 1 / 3),
                                                                               target * (1 - 0.9 * 2 / 3)])
    loss = lambda rs, h: [r[h.index("loss")] for r in rs]  # noqa: E731
    assert loss(rows, head)[:4] == loss(o_rows, o_head)[:4]  # the same training until the anneal starts
    assert "# from step_000000003" in (br / "command.txt").read_text()


def test_static_robots_flag_reaches_the_multi_robot_stages_and_trains(tmp_path):
    """``--static-robots``: the multi-robot stages' training scenes stand that share of their robots
    still (``episode.static_fraction``), the single-robot stages none; bad values are refused with
    the flag's name; a run with it trains to finite weights and records the flag."""
    cfg = TrainConfig(static_robots=0.25).validate()
    assert cfg.env_config("multi-10-swap").episode.static_fraction == 0.25
    assert cfg.env_config("single-30").episode.static_fraction == 0.0
    assert TrainConfig().env_config("multi-10").episode.static_fraction == 0.0
    for bad in (-0.1, 1.0, float("nan")):
        with pytest.raises(ValueError, match="--static-robots"):
            TrainConfig(static_robots=bad).validate()
    tiny = dict(TINY, preset="multi-10", stages=("multi-10",), num_envs_multi=1)
    out = train(TrainConfig(**tiny, static_robots=0.5, total_steps=2 * 80, out=str(tmp_path / "s")))
    pol = checkpoint.load(out)
    assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(pol.params))
    saved = json.loads((tmp_path / "s" / "config.json").read_text())
    assert saved["train"]["static_robots"] == 0.5 and saved["env"]["episode"]["static_fraction"] == 0.5
