"""Fault injection (issue 16): every public entry point, walked through a table of bad inputs.

For each row: a non-zero exit (or, for the Python API, an exception) with a one-line message
that names the offending file or field, no traceback, and no file changed in the run,
checkpoint, export or scenario folders the row was given (sizes, mtimes and sha256 compared).
The commands run in-process through their ``main(argv)``; two rows run the real
``python -m ...`` in a subprocess (the README's first command a second time, and a damaged
orbax file, whose late tensorstore callbacks used to print tracebacks at exit).

Rows whose message comes from the command-line parser (argparse's usage + one ``error:`` line,
tyro's boxed message) are marked ``parser``: there the one line naming the flag is checked
inside the parser's own format.
"""
from __future__ import annotations

import hashlib
import importlib
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lstp_jax import checkpoint

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "checkpoints" / "cnn"  # the smallest shipped checkpoint (1.2 MB)
TINY_FLAGS = ["--preset", "single-5", "--no-curriculum", "--net-hidden", "8", "--num-envs", "2", "--max-steps", "30",
              "--ppo.rollout-len", "8", "--ppo.minibatches", "2", "--ppo.epochs", "1", "--no-progress",
              "--no-tensorboard", "--total-steps", "16"]


def snapshot(folder: Path) -> dict:
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns, hashlib.sha256(p.read_bytes()).hexdigest())
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _flip(folder: Path) -> None:
    """XOR one byte in the middle of the largest file under ``folder`` (array data)."""
    f = max((p for p in folder.rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)
    b = bytearray(f.read_bytes())
    b[len(b) // 2] ^= 0x40
    f.write_bytes(bytes(b))


@pytest.fixture(scope="module")
def w(tmp_path_factory) -> dict:
    """The inputs: a run folder with a checksummed checkpoint, damaged copies of it, an export
    and scenario files, all under one folder whose files no row may change."""
    from export import export_policy
    base = tmp_path_factory.mktemp("faults")
    pol = checkpoint.load(SHIPPED)
    run = base / "run"
    run.mkdir()
    for f in ("config.json", "metrics.csv", "command.txt", "curriculum.log"):
        shutil.copy(SHIPPED / f, run / f)
    good = checkpoint.save(run, pol.meta["update"], pol.params, None, dict(pol.meta))
    flipped = base / "flipped"
    shutil.copytree(good, flipped)
    _flip(flipped / "params")
    manifest = base / "manifest"
    shutil.copytree(good, manifest)
    m = manifest / "params" / "manifest.ocdbt"
    b = bytearray(m.read_bytes())
    b[len(b) // 3:len(b) // 3 + 64] = bytes(64)
    m.write_bytes(bytes(b))
    nan = base / "nan"  # non-finite weights in a checkpoint from before the checksums
    params = {"params": {**pol.params["params"]}}
    params["params"]["actor"] = {k: np.full_like(v, np.nan) for k, v in params["params"]["actor"].items()}
    ck = checkpoint.save(nan, 1, params, None, dict(pol.meta))
    meta = json.loads(checkpoint.meta_file(ck).read_text())
    meta.pop("params_sha256", None)
    checkpoint.meta_file(ck).write_text(json.dumps(meta))
    exported = export_policy(pol.policy, pol.params, pol.config, base / "exported", dict(pol.meta),
                             net_kwargs=pol.net_kwargs)
    bad_weights = base / "exported-nan"
    shutil.copytree(exported, bad_weights)
    with np.load(exported / "weights.npz") as z:
        wts = {k: z[k] for k in z.files}
    wts["actor/bias"] = np.array([np.inf, 0.0], np.float32)
    np.savez(bad_weights / "weights.npz", **wts)
    truncated = base / "exported-cut"
    shutil.copytree(exported, truncated)
    (truncated / "weights.npz").write_bytes((exported / "weights.npz").read_bytes()[:1000])
    good_scene = {"arena": [8, 8], "obstacles": [{"shape": "cube", "x": 2.0, "y": 0.0, "yaw": 0.3}],
                  "agents": [{"x": 0.0, "y": 0.0, "yaw": 0.0, "goal": [3.5, 2.0]}]}
    scenes = {}
    for name, change in {
        "nan_yaw": lambda d: d["obstacles"][0].update(yaw=float("nan")),
        "text_yaw": lambda d: d["obstacles"][0].update(yaw="0.3"),
        "inf_arena": lambda d: d.update(arena=[float("inf"), 8]),
        "outside": lambda d: d["agents"][0].update(x=-4.5),
        "goal_in_obstacle": lambda d: d["agents"][0].update(goal=[2.0, 0.2]),
    }.items():
        d = json.loads(json.dumps(good_scene))
        change(d)
        scenes[name] = base / f"{name}.json"
        scenes[name].write_text(json.dumps(d))
    (base / "not_json.json").write_text("{nope")
    (base / "records_list.json").write_text("[]")
    return {"base": base, "run": run, "good": good, "flipped": flipped, "manifest": manifest, "nan": nan,
            "exported": exported, "bad_weights": bad_weights, "truncated": truncated, **scenes}


def _main(module: str):
    return importlib.import_module(module).main


# (id, entry point, argv(w, tmp), text the message must hold, parser-formatted)
CLI_ROWS = [
    # python -m lstp_jax.train
    ("train/run-folder-exists", "lstp_jax.train", lambda w, t: TINY_FLAGS + ["--out", str(w["run"])],
     "--overwrite", False),
    ("train/resume-missing-path", "lstp_jax.train", lambda w, t: ["--resume", str(t / "nowhere")],
     "no config.json", False),
    ("train/resume-and-overwrite", "lstp_jax.train", lambda w, t: ["--resume", str(w["run"]), "--overwrite"],
     "exclude each other", False),
    ("train/bad-flag-value", "lstp_jax.train", lambda w, t: TINY_FLAGS + ["--control-hz", "nan", "--out", str(t / "n")],
     "--control-hz", False),
    ("train/flag-not-a-number", "lstp_jax.train", lambda w, t: TINY_FLAGS + ["--seed", "abc", "--out", str(t / "n")],
     "--seed", True),
    ("train/out-is-a-file", "lstp_jax.train", lambda w, t: TINY_FLAGS + ["--out", str(w["nan_yaw"])],
     "is a file", False),
    ("train/init-params-non-finite", "lstp_jax.train",
     lambda w, t: TINY_FLAGS + ["--init-params", str(w["nan"]), "--out", str(t / "n")],
     "non-finite", False),
    # python -m lstp_jax.evaluate
    ("evaluate/missing-checkpoint", "lstp_jax.evaluate", lambda w, t: [str(t / "nowhere")], "does not exist", False),
    ("evaluate/corrupt-checkpoint-byte", "lstp_jax.evaluate", lambda w, t: [str(w["flipped"])],
     "does not match the checksum", False),
    ("evaluate/non-finite-weights", "lstp_jax.evaluate", lambda w, t: [str(w["nan"])], "non-finite", False),
    ("evaluate/damaged-orbax-file", "lstp_jax.evaluate", lambda w, t: [str(w["manifest"])], "params do not load",
     False),
    ("evaluate/nan-yaw-scenario", "lstp_jax.evaluate", lambda w, t: ["orca", "--scenario", str(w["nan_yaw"])],
     "nan_yaw.json: obstacles[0].yaw = NaN is not a finite number", False),
    ("evaluate/text-yaw-scenario", "lstp_jax.evaluate",
     lambda w, t: [str(w["good"]), "--scenario", str(w["text_yaw"])], 'obstacles[0].yaw = "0.3"', False),
    ("evaluate/infinite-arena", "lstp_jax.evaluate", lambda w, t: ["orca", "--scenario", str(w["inf_arena"])],
     "arena[0] = Infinity", False),
    ("evaluate/agent-outside-arena", "lstp_jax.evaluate", lambda w, t: ["orca", "--scenario", str(w["outside"])],
     "agents[0].x = -4.5 is outside the arena", False),
    ("evaluate/goal-in-obstacle", "lstp_jax.evaluate",
     lambda w, t: ["orca", "--scenario", str(w["goal_in_obstacle"])], "agents[0] has its goal inside an obstacle",
     False),
    ("evaluate/bad-episodes", "lstp_jax.evaluate", lambda w, t: ["orca", "--episodes", "0"], "--episodes", False),
    ("evaluate/episodes-not-a-number", "lstp_jax.evaluate", lambda w, t: ["orca", "--episodes", "x"], "--episodes",
     True),
    ("evaluate/json-is-a-folder", "lstp_jax.evaluate", lambda w, t: ["orca", "--json", str(t)], "is a folder",
     False),
    # python -m lstp_jax.feasibility
    ("feasibility/records-missing", "lstp_jax.feasibility", lambda w, t: ["--records", str(t / "none.json")],
     "--records", False),
    ("feasibility/records-not-json", "lstp_jax.feasibility", lambda w, t: ["--records", str(w["base"] / "not_json.json")],
     "is not JSON", False),
    ("feasibility/records-not-an-eval-file", "lstp_jax.feasibility",
     lambda w, t: ["--records", str(w["base"] / "records_list.json")], "no 'results' list", False),
    ("feasibility/bad-res", "lstp_jax.feasibility", lambda w, t: ["--res", "0"], "--res", False),
    ("feasibility/bad-episodes", "lstp_jax.feasibility", lambda w, t: ["--episodes", "0"], "--episodes", False),
    ("feasibility/unknown-protocol", "lstp_jax.feasibility", lambda w, t: ["--protocol", "table9"],
     "unknown protocol 'table9'", False),
    # python -m pybullet_check.eval
    ("pybullet/missing-checkpoint", "pybullet_check.eval", lambda w, t: [str(t / "nowhere")], "does not exist",
     False),
    ("pybullet/corrupt-checkpoint-byte", "pybullet_check.eval", lambda w, t: [str(w["flipped"])],
     "does not match the checksum", False),
    ("pybullet/non-finite-weights", "pybullet_check.eval", lambda w, t: [str(w["nan"])], "non-finite", False),
    ("pybullet/nan-yaw-scenario", "pybullet_check.eval", lambda w, t: ["orca", "--scenario", str(w["nan_yaw"])],
     "obstacles[0].yaw = NaN", False),
    ("pybullet/bad-max-steps", "pybullet_check.eval", lambda w, t: ["orca", "--max-steps", "-1"], "--max-steps",
     False),
    # python -m export
    ("export/missing-checkpoint", "export.__main__", lambda w, t: [str(t / "nowhere"), "--out", str(t / "x")],
     "does not exist", False),
    ("export/corrupt-checkpoint-byte", "export.__main__", lambda w, t: [str(w["flipped"]), "--out", str(t / "x")],
     "does not match the checksum", False),
    ("export/non-finite-weights", "export.__main__", lambda w, t: [str(w["nan"]), "--out", str(t / "x")],
     "non-finite", False),
    ("export/out-is-a-file", "export.__main__", lambda w, t: [str(w["good"]), "--out", str(w["nan_yaw"])],
     "cannot write there", False),
    ("export/no-out-flag", "export.__main__", lambda w, t: [str(w["good"])], "--out", True),
]


@pytest.mark.parametrize("row", CLI_ROWS, ids=[r[0] for r in CLI_ROWS])
def test_cli_fault(row, w, tmp_path, capsys):
    name, module, argv, needle, parser = row
    main = _main(module)
    args = argv(w, tmp_path)
    before = snapshot(w["base"])
    capsys.readouterr()
    try:
        code = main(args)
    except SystemExit as e:
        code = e.code
    out, err = capsys.readouterr()
    assert code not in (0, None), f"{name}: exit {code}\n{out}\n{err}"
    assert "Traceback" not in out + err
    lines = err.strip().splitlines()
    if parser:  # the parser's own format (argparse: usage + one error line; tyro: a box) naming the flag
        assert needle in err and ("error:" in lines[-1] or "error" in lines[0].lower()), err
    else:
        assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], err
    assert snapshot(w["base"]) == before, f"{name} changed files"
    assert not (tmp_path / "n").exists() and not (tmp_path / "x").exists()


def _api_rows():
    from export.runtime import Policy
    from lstp_jax.config import preset
    from lstp_jax.env import NavEnv
    from lstp_jax.scenario import ScenarioError
    cfg = preset("single-5")

    def act_nan_goal(w):
        p = Policy.load(w["exported"])
        p.act(np.full((p.frames, p.beams), 2.0, np.float32), [np.nan, 0.0], [0.0, 0.0])

    return [
        ("runtime/load-missing-folder", lambda w: Policy.load(w["base"] / "nowhere"), FileNotFoundError,
         "nowhere/policy.json: no such file"),
        ("runtime/load-non-finite-weights", lambda w: Policy.load(w["bad_weights"]), ValueError,
         "weights.npz: actor/bias has 1 non-finite"),
        ("runtime/load-truncated-weights", lambda w: Policy.load(w["truncated"]), ValueError,
         "exported-cut/weights.npz: unreadable"),
        ("runtime/load-infinite-limit", lambda w: Policy.load(w["exported"], v_limit=math.inf), ValueError,
         "v_limit=inf"),
        ("runtime/act-nan-goal", act_nan_goal, ValueError, "goal has non-finite values"),
        ("navenv/missing-scenario", lambda w: NavEnv.from_scenario(w["base"] / "none.json", cfg), ScenarioError,
         "none.json' does not exist"),
        ("navenv/nan-yaw", lambda w: NavEnv.from_scenario(w["nan_yaw"], cfg), ScenarioError,
         "obstacles[0].yaw = NaN is not a finite number"),
        ("navenv/text-yaw", lambda w: NavEnv.from_scenario(w["text_yaw"], cfg), ScenarioError,
         'obstacles[0].yaw = "0.3" is not a finite number'),
        ("navenv/infinite-arena", lambda w: NavEnv.from_scenario(w["inf_arena"], cfg), ScenarioError,
         "arena[0] = Infinity is not a finite number"),
        ("navenv/agent-outside-arena", lambda w: NavEnv.from_scenario(w["outside"], cfg), ScenarioError,
         "agents[0].x = -4.5 is outside the arena"),
        ("navenv/goal-in-obstacle", lambda w: NavEnv.from_scenario(w["goal_in_obstacle"], cfg), ScenarioError,
         "agents[0] has its goal inside an obstacle"),
        ("navenv/not-json", lambda w: NavEnv.from_scenario(w["base"] / "not_json.json", cfg), ScenarioError,
         "not_json.json: not valid JSON"),
    ]


API_IDS = ["runtime/load-missing-folder", "runtime/load-non-finite-weights", "runtime/load-truncated-weights",
           "runtime/load-infinite-limit", "runtime/act-nan-goal", "navenv/missing-scenario", "navenv/nan-yaw",
           "navenv/text-yaw", "navenv/infinite-arena", "navenv/agent-outside-arena", "navenv/goal-in-obstacle",
           "navenv/not-json"]


@pytest.mark.parametrize("name", API_IDS)
def test_api_fault(name, w):
    rows = {r[0]: r[1:] for r in _api_rows()}
    call, exc, needle = rows[name]
    before = snapshot(w["base"])
    with pytest.raises(exc) as e:
        call(w)
    msg = str(e.value)
    assert "\n" not in msg and needle in msg, msg
    assert snapshot(w["base"]) == before


def test_pybullet_eval_without_pybullet(monkeypatch, capsys):
    """Without the extra: --help says what to install, a run says it in one line (exit 2)."""
    import pybullet_check
    monkeypatch.setitem(sys.modules, "pybullet", None)  # `import pybullet` -> ModuleNotFoundError
    for sub in ("eval", "world", "lidar"):
        monkeypatch.delitem(sys.modules, f"pybullet_check.{sub}", raising=False)
        monkeypatch.setattr(pybullet_check, sub, None, raising=False)
    mod = importlib.import_module("pybullet_check.eval")
    with pytest.raises(SystemExit) as e:
        mod.main(["--help"])
    assert e.value.code == 0 and "pip install -e '.[pybullet]'" in capsys.readouterr().out
    assert mod.main(["orca"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pybullet is not installed" in err and "pip install -e '.[pybullet]'" in err


def _python(args, cwd, timeout=300):
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", *args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout)


def test_readme_train_command_twice(w, tmp_path):
    """`python -m lstp_jax.train` with runs/default already there: exit 2 before any work, one line
    naming --overwrite and --resume, the old run untouched."""
    shutil.copytree(w["run"], tmp_path / "runs" / "default")
    before = snapshot(tmp_path)
    p = _python(["lstp_jax.train"], tmp_path)
    assert p.returncode == 2, p.stderr[-2000:]
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "runs/default already holds a run" in lines[0], p.stderr
    assert "python -m lstp_jax.train --overwrite" in lines[0] and "--resume runs/default" in lines[0]
    assert "Traceback" not in p.stdout + p.stderr
    assert snapshot(tmp_path) == before


def test_export_damaged_checkpoint_subprocess(w, tmp_path):
    """A damaged orbax manifest through the real command: one line, exit 2, and none of the
    'Event loop is closed' tracebacks tensorstore's late callbacks printed at exit."""
    before = snapshot(w["base"])
    p = _python(["export", str(w["manifest"]), "--out", str(tmp_path / "x")], ROOT)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "params do not load" in lines[0] and str(w["manifest"]) in lines[0], p.stderr
    assert "Traceback" not in p.stderr and "Event loop is closed" not in p.stderr
    assert snapshot(w["base"]) == before and not (tmp_path / "x").exists()
