"""Tests of export/ (SPEC §11): exporter, numpy runtime vs Flax, LaserScan adapter, Navigator."""
from __future__ import annotations

import json
import math
import subprocess
import sys
import textwrap
import types
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from export import config_hash, export_policy
from export.runtime import Navigator, Policy, goal_features, scan_to_frame, wrap_angle
from lstp_jax.config import preset
from lstp_jax.networks import POLICIES, command_from_action, init_params, make_network

ROOT = Path(__file__).resolve().parents[1]
CFG = preset("single-30")
B = 8


def _inputs(seed=0, b=B):
    rng = np.random.default_rng(seed)
    scans = rng.uniform(0.0, 4.0, (b, 5, 130)).astype(np.float32)
    goal = np.stack([rng.uniform(1e-6, 4.0, b), rng.uniform(-math.pi, math.pi, b)], 1).astype(np.float32)
    vel = np.stack([rng.uniform(0.0, 1.0, b), rng.uniform(-math.pi, math.pi, b)], 1).astype(np.float32)
    return scans, goal, vel


def _random_params(net, seed):
    """Random parameters of ``net``'s shapes (numpy; much cheaper than eager Flax init on a
    loaded 2-core machine, and O(1) outputs instead of the tiny-initialised action head)."""
    shapes = jax.eval_shape(lambda: init_params(net, jax.random.key(0)))
    rng = np.random.default_rng(seed)

    def fill(x):
        fan_in = int(np.prod(x.shape[:-1])) if len(x.shape) >= 2 else 10
        return (rng.standard_normal(x.shape) / math.sqrt(fan_in)).astype(np.float32)

    return jax.tree_util.tree_map(fill, shapes)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """Per policy: (params, export dir, Flax mean / v / w on _inputs())."""
    scans, goal, vel = _inputs()
    out = {}
    for i, name in enumerate(POLICIES):
        net = make_network(name)
        params = _random_params(net, i)
        d = export_policy(name, params, CFG, tmp_path_factory.mktemp(name),
                          {"step": 1234, "config_hash": "abc123"})
        mean, _, _ = jax.jit(net.apply)(params, scans, np.concatenate([goal, vel], 1))
        v, w = command_from_action(mean, CFG.robot.v_max, CFG.robot.w_max)
        out[name] = (params, d, np.asarray(mean), np.asarray(v), np.asarray(w))
    return out


# ------------------------------------------------------------------------------------------
# runtime == Flax
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", POLICIES)
def test_runtime_matches_flax(exported, name):
    _, d, mean, v, w = exported[name]
    assert np.abs(mean).max() > 0.1  # non-trivial outputs
    pol = Policy.load(d)
    scans, goal, vel = _inputs()
    np.testing.assert_allclose(pol.action_mean(scans, goal, vel), mean, atol=1e-5, rtol=0)
    v2, w2 = pol.act(scans, goal, vel)
    assert v2.shape == (B,) and w2.shape == (B,) and v2.dtype == np.float32
    np.testing.assert_allclose(v2, v, atol=1e-5, rtol=0)
    np.testing.assert_allclose(w2, w, atol=1e-5, rtol=0)
    # single (unbatched) inputs: floats, same values
    for b in (0, B - 1):
        vs, ws = pol.act(scans[b], goal[b], vel[b])
        assert isinstance(vs, float) and isinstance(ws, float)
        assert abs(vs - v[b]) < 1e-5 and abs(ws - w[b]) < 1e-5
    # float64 / list inputs are accepted
    vs, ws = pol.act(scans[0].astype(np.float64).tolist(), list(goal[0]), tuple(vel[0]))
    assert abs(vs - v[0]) < 1e-5 and abs(ws - w[0]) < 1e-5


@pytest.mark.parametrize("name", ["lstp", "cnn"])
def test_runtime_matches_flax_with_log_ranges(tmp_path, name):
    """A policy trained with ``range_encoding: log``: policy.json says so and the numpy runtime
    encodes the ranges as the Flax network does (to 1e-5), which the linear reading would not."""
    net = make_network(name, range_encoding="log", range_floor=0.18)
    params = _random_params(net, 11)
    d = export_policy(name, params, CFG, tmp_path / name, {"step": 1, "config_hash": "x"},
                      net_kwargs={"range_encoding": "log", "range_floor": 0.18})
    spec = json.loads((d / "policy.json").read_text())
    assert spec["normalisation"]["range_encoding"] == "log" and spec["normalisation"]["range_floor"] == 0.18
    scans, goal, vel = _inputs(3)
    mean, _, _ = jax.jit(net.apply)(params, scans, np.concatenate([goal, vel], 1))
    pol = Policy.load(d)
    np.testing.assert_allclose(pol.action_mean(scans, goal, vel), np.asarray(mean), atol=1e-5, rtol=0)
    lin, _, _ = jax.jit(make_network(name).apply)(params, scans, np.concatenate([goal, vel], 1))
    assert np.abs(np.asarray(lin) - np.asarray(mean)).max() > 1e-3
    spec["normalisation"]["range_encoding"] = "sqrt"
    (d / "policy.json").write_text(json.dumps(spec))
    with pytest.raises(ValueError, match="range_encoding = 'sqrt' is unknown"):
        Policy.load(d)


def test_policy_json(exported):
    _, d, *_ = exported["lstp"]
    spec = json.loads((d / "policy.json").read_text())
    assert spec["policy"] == "lstp"
    assert spec["layers"] == {"encoder": "gru", "attention": True, "hidden": 256, "gru_layers": 2,
                              "heads": 4, "state_features": 256, "mlp": [256, 128], "action_dim": 2}
    assert spec["lidar"]["beam_count"] == 130 and spec["lidar"]["frames"] == 5
    assert spec["lidar"]["fov"] == pytest.approx(math.pi) and spec["lidar"]["max_range"] == 4.0
    assert spec["goal_clip"] == 4.0
    assert spec["action"]["v_max"] == 1.0 and spec["action"]["w_max"] == pytest.approx(math.pi)
    n = spec["normalisation"]
    assert (n["max_range"], n["goal_distance"], n["v"]) == (4.0, 4.0, 1.0)
    assert n["goal_heading"] == pytest.approx(math.pi) and n["w"] == pytest.approx(math.pi)
    assert spec["step"] == 1234 and spec["config_hash"] == "abc123"
    assert spec["param_count"] == 1_350_789
    with np.load(d / "weights.npz") as z:
        assert set(z.files) == set(spec["weights"]["shapes"])
        assert z["gru_0/wi"].shape == (130, 768) and z["gru_0/wi"].dtype == np.float32
    cnn = json.loads((exported["cnn"][1] / "policy.json").read_text())
    assert cnn["layers"] == {"channels": [32, 32], "kernels": [5, 3], "strides": [2, 2],
                             "dense": [256, 128], "action_dim": 2}
    assert len(config_hash(CFG)) == 16 and config_hash(CFG) == config_hash(preset("single-30"))
    assert config_hash(CFG) != config_hash(preset("multi-10"))


def test_export_rejects_bad_input(exported, tmp_path):
    params = exported["lstp"][0]
    with pytest.raises(ValueError, match="lstp, gru, linear, cnn"):
        export_policy("mlp", params, CFG, tmp_path)
    with pytest.raises(ValueError, match="do not match policy 'gru'"):
        export_policy("gru", params, CFG, tmp_path)  # lstp params have attention weights
    small = CFG.override(lidar={"beam_count": 64})
    with pytest.raises(ValueError, match="shapes do not match"):
        export_policy("lstp", params, small, tmp_path)


def test_act_validation(exported):
    pol = Policy.load(exported["gru"][1])
    scans, goal, vel = _inputs()
    with pytest.raises(ValueError, match="frames must be"):
        pol.act(scans[:, :4], goal, vel)
    with pytest.raises(ValueError, match="goal and vel"):
        pol.act(scans, goal[:3], vel)
    bad = goal.copy()
    bad[0, 1] = np.nan
    with pytest.raises(ValueError, match="goal has non-finite values"):
        pol.act(scans[0], bad[0], vel[0])
    with pytest.raises(ValueError, match="vel has non-finite values"):
        pol.act(scans, goal, vel * np.inf)


def test_act_cleans_beams_as_the_laserscan_adapter(exported):
    """Issue 16: +-inf, NaN and negative beams count as max range, 1e6 m is clipped to it, in
    act exactly as in scan_to_frame (one shared clean_ranges); one +inf beam no longer flips
    the command."""
    from export.runtime import clean_ranges
    pol = Policy.load(exported["lstp"][1])
    scans, goal, vel = _inputs(3, 4)
    dirty = scans.copy()
    dirty[:, -1, [0, 7, 20, 64, 100, 129]] = [np.inf, -np.inf, np.nan, -0.5, 1e6, 4.0 + 1e-3]
    clean = scans.copy()
    clean[:, -1, [0, 7, 20, 64, 100, 129]] = 4.0
    np.testing.assert_array_equal(clean_ranges(dirty, 4.0), clean)
    v, w = pol.act(dirty, goal, vel)
    v0, w0 = pol.act(clean, goal, vel)
    np.testing.assert_array_equal(v, v0)
    np.testing.assert_array_equal(w, w0)
    assert pol.act(dirty[0], goal[0], vel[0]) == pol.act(clean[0], goal[0], vel[0])
    # the adapter: the same readings through a 360-beam LaserScan give the same frame values
    raw = np.full(360, 2.0, np.float32)
    raw[[0, 1, 2, 3, 4]] = [np.inf, -np.inf, np.nan, -0.5, 1e6]
    np.testing.assert_array_equal(clean_ranges(raw, 4.0, 0.0, 1e9)[:5], 4.0)
    assert np.all(scan_to_frame(raw, -math.pi, math.radians(1.0), 0.0, 1e9) <= 4.0)


def test_policy_load_refuses_non_finite_limits_and_weights(exported, tmp_path):
    import shutil
    d = exported["linear"][1]
    for bad in (dict(v_limit=math.inf), dict(w_limit=math.nan), dict(v_limit=-1.0)):
        with pytest.raises(ValueError, match="platform limits must be finite numbers > 0"):
            Policy.load(d, **bad)
    e = tmp_path / "e"
    shutil.copytree(d, e)
    spec = json.loads((e / "policy.json").read_text())
    spec["action"]["v_max"] = math.inf
    (e / "policy.json").write_text(json.dumps(spec))
    with pytest.raises(ValueError, match=r"policy.json: action.v_max = inf must be a finite number"):
        Policy.load(e)
    shutil.copy(d / "policy.json", e / "policy.json")
    with np.load(d / "weights.npz") as z:
        w = {k: z[k] for k in z.files}
    w["actor/dense_2/bias"] = np.array([np.nan, 0.0], np.float32)
    np.savez(e / "weights.npz", **w)
    with pytest.raises(ValueError, match=r"weights.npz: actor/dense_2/bias has 1 non-finite"):
        Policy.load(e)
    with pytest.raises(FileNotFoundError, match=r"nowhere/policy.json: no such file"):
        Policy.load(tmp_path / "nowhere")


def test_flops_and_bytes(exported):
    f = {n: Policy.load(exported[n][1]).flops_per_decision() for n in POLICIES}
    assert f["lstp"] > f["gru"] > f["linear"] > f["cnn"] > 0
    assert 3e6 < f["lstp"] < 2e7
    assert Policy.load(exported["lstp"][1]).weight_bytes() > 3e6


def test_runtime_is_numpy_only(exported):
    """export.runtime imports and runs with jax, flax, torch, ... made unimportable."""
    d = exported["lstp"][1]
    script = textwrap.dedent(f"""
        import sys
        BLOCK = ("jax", "jaxlib", "flax", "torch", "tensorflow", "optax", "orbax", "chex", "lstp_jax")
        class Blocker:
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] in BLOCK:
                    raise ImportError("blocked for this test: " + name)
                return None
        sys.meta_path.insert(0, Blocker())
        for m in BLOCK:
            sys.modules.pop(m, None)
        import numpy as np
        from export.runtime import Policy, Navigator, scan_to_frame
        pol = Policy.load({str(d)!r})
        v, w = pol.act(np.full((5, 130), 2.0, np.float32), np.array([1.0, 0.5]), np.array([0.2, 0.0]))
        nav = Navigator(pol)
        ranges = [1.5] * 360
        v2, w2 = nav.step_scan(ranges, 0.0, np.pi / 180, 0.12, 3.5, (0, 0, 0), (1, 1), (0, 0))
        bad = [m for m in sys.modules if m.split(".")[0] in BLOCK]
        assert not bad, bad
        print("OK", v, w, v2, w2)
    """)
    r = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True,
                       timeout=60, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("OK")


# ------------------------------------------------------------------------------------------
# platform scaling
# ------------------------------------------------------------------------------------------
def test_platform_scaling(exported):
    d = exported["lstp"][1]
    trained = Policy.load(d)
    tb3 = Policy.load(d, v_limit=0.22, w_limit=2.84)
    kv, kw = 0.22 / 1.0, 2.84 / math.pi
    scans, goal, vel = _inputs(3)
    vel_tb3 = vel * np.array([kv, kw], np.float32)  # what the slower platform measures
    v, w = trained.act(scans, goal, vel)
    v3, w3 = tb3.act(scans, goal, vel_tb3)
    np.testing.assert_allclose(v3, v * kv, atol=1e-6)
    np.testing.assert_allclose(w3, w * kw, atol=1e-5)
    assert np.all((v3 >= 0) & (v3 <= 0.22)) and np.all(np.abs(w3) <= 2.84)
    with pytest.raises(ValueError, match="limits"):
        Policy.load(d, v_limit=0.0)


# ------------------------------------------------------------------------------------------
# LaserScan adapter
# ------------------------------------------------------------------------------------------
DEG = math.pi / 180
SPACING = 180.0 / 129  # trained beam spacing, degrees


def _lds01_wall(dist=1.0, range_max=3.5):
    """360 readings at 1 deg from angle_min = 0 (0..359 deg, ccw): a wall ``dist`` m ahead
    (perpendicular to the heading); no return (inf) where the wall is beyond range_max."""
    deg = np.arange(360)
    rel = np.where(deg > 180, deg - 360, deg)  # wrapped to (-180, 180]
    with np.errstate(divide="ignore"):
        r = dist / np.cos(rel * DEG)
    r = np.where((np.cos(rel * DEG) > 1e-12) & (r <= range_max), r, np.inf)
    return r.astype(np.float32), rel


def test_scan_wall_hand_computed():
    r, rel = _lds01_wall()
    r[0] = np.nan  # straight ahead: NaN
    r[10] = 0.0  # LDS-01 "no return"
    r[30] = 0.5  # a close obstacle at 30 deg
    r[350] = 0.05  # below range_min 0.12: invalid
    frame = scan_to_frame(r, 0.0, DEG, 0.12, 3.5)
    assert frame.shape == (130,) and frame.dtype == np.float32
    # hand computation, beam by beam: readings at whole degrees within +-SPACING/2 of the beam
    sec = lambda deg: 1.0 / math.cos(deg * DEG)  # noqa: E731
    assert frame[0] == 4.0 and frame[129] == 4.0  # +-90 deg: parallel to the wall, no return
    # beam 64 at -0.698 deg covers readings -1 and 0; 0 is NaN -> min is 1/cos(1 deg)
    assert frame[64] == pytest.approx(sec(1), abs=1e-6)
    assert frame[65] == pytest.approx(sec(1), abs=1e-6)  # +0.698 deg: readings 0 (NaN) and 1
    assert frame[72] == pytest.approx(sec(11), abs=1e-6)  # 10.47 deg: readings 10 (0 -> invalid), 11
    assert frame[71] == pytest.approx(sec(9), abs=1e-6)  # 9.07 deg: reading 9 only
    assert frame[86] == pytest.approx(0.5, abs=1e-7)  # exactly 30 deg: reading 30
    assert frame[85] == pytest.approx(sec(28), abs=1e-6)  # 28.6 deg: readings 28, 29
    assert frame[87] == pytest.approx(sec(31), abs=1e-6)  # 31.4 deg: readings 31, 32
    assert frame[57] == pytest.approx(sec(11), abs=1e-6)  # -10.47 deg: readings -11, -10 (350: < range_min)
    # the wall leaves range_max (3.5 m) beyond acos(1/3.5) = 73.4 deg: those beams read max range
    far = np.abs(-90 + np.arange(130) * SPACING) > 74.1
    assert np.all(frame[far] == 4.0)
    # every beam: min over the whole-degree readings of its interval, computed independently
    theta = -90 + np.arange(130) * SPACING
    clean, _ = _lds01_wall()
    clean[[0, 10, 350]] = np.inf
    clean[30] = 0.5
    clean = np.where(np.isfinite(clean), clean, 4.0)
    for i, t in enumerate(theta):
        degs = [d for d in range(-180, 181) if abs(d - t) <= SPACING / 2 + 1e-9]
        assert frame[i] == pytest.approx(min(clean[d % 360] for d in degs), abs=1e-6), i


def test_scan_invalid_values_and_clip():
    r = np.full(360, 10.0, np.float32)  # valid per the sensor (range_max 12) but beyond 4 m
    r[:5] = [np.inf, -np.inf, np.nan, 0.0, -1.0]
    frame = scan_to_frame(r, 0.0, DEG, 0.1, 12.0)
    assert np.all(frame == 4.0)
    r2 = np.full(360, 2.0)
    r2[100:200] = np.nan  # behind the robot: ignored
    np.testing.assert_array_equal(scan_to_frame(r2, 0.0, DEG, 0.1, 12.0), 2.0)


def test_scan_missing_coverage():
    r = np.ones(90, np.float32)  # -45..44 deg only
    with pytest.raises(ValueError, match=r"does not cover.*-90\.0"):
        scan_to_frame(r, -45 * DEG, DEG, 0.1, 10.0)
    # exactly the front half (181 readings, -90..90 deg) covers it
    frame = scan_to_frame(np.ones(181), -90 * DEG, DEG, 0.1, 10.0)
    np.testing.assert_array_equal(frame, 1.0)
    with pytest.raises(ValueError, match="invalid LaserScan"):
        scan_to_frame(np.ones(10), 0.0, 0.0, 0.1, 10.0)


def test_scan_clockwise_and_offset():
    rng = np.random.default_rng(1)
    r = rng.uniform(0.2, 3.0, 360).astype(np.float32)
    ccw = scan_to_frame(r, 0.0, DEG, 0.1, 10.0)
    # the same readings listed clockwise: reading k at -k deg
    cw = scan_to_frame(np.concatenate([r[:1], r[1:][::-1]]), 0.0, -DEG, 0.1, 10.0)
    np.testing.assert_array_equal(cw, ccw)
    # a sensor mounted yawed by +90 deg: its reading at -90 deg looks straight ahead
    off = scan_to_frame(np.roll(r, 90), 0.0, DEG, 0.1, 10.0, angle_offset=-90 * DEG)
    np.testing.assert_allclose(off, ccw)


def test_scan_sparse_nearest():
    r = np.arange(90, dtype=np.float32) * 0.01 + 1.0  # 4 deg spacing: most intervals empty
    frame = scan_to_frame(r, 0.0, 4 * DEG, 0.1, 10.0)
    theta = -90 + np.arange(130) * SPACING
    pos = np.mod(theta, 360) / 4  # in units of the reading spacing
    lo, hi = np.floor(pos).astype(int), np.ceil(pos).astype(int)
    pick = np.where(pos - lo < hi - pos, r[lo % 90], r[hi % 90])
    tie = np.isclose(pos - lo, hi - pos)  # e.g. beam 0 at 270 deg, between 268 and 272
    pick = np.where(tie, np.minimum(r[lo % 90], r[hi % 90]), pick)
    assert tie[0] and tie[86]
    np.testing.assert_allclose(frame, pick, atol=1e-7)


# ------------------------------------------------------------------------------------------
# Navigator
# ------------------------------------------------------------------------------------------
def test_goal_features_hand_computed():
    f = goal_features((1.0, 2.0, math.pi / 2), (1.0, 5.0))
    np.testing.assert_allclose(f, [3.0, 0.0], atol=1e-6)
    f = goal_features((1.0, 2.0, math.pi / 2), (0.0, 2.0))  # goal at -x, robot faces +y: left
    np.testing.assert_allclose(f, [1.0, math.pi / 2], atol=1e-6)
    f = goal_features((1.0, 2.0, math.pi / 2), (2.0, 2.0))  # right
    np.testing.assert_allclose(f, [1.0, -math.pi / 2], atol=1e-6)
    f = goal_features((0.0, 0.0, 0.0), (-1.0, 0.0))  # straight behind: +pi, not -pi
    assert f[1] == pytest.approx(math.pi)
    f = goal_features((0.0, 0.0, 1.5 * math.pi), (1.0, 0.0))  # yaw 270 deg: faces -y, +x is left
    np.testing.assert_allclose(f, [1.0, math.pi / 2], atol=1e-6)
    f = goal_features((0.0, 0.0, -3.0), (3.0, 4.0))  # 5 m away: clipped; heading atan2(4,3)+3 wrapped
    assert f[0] == 4.0 and f[1] == pytest.approx(math.atan2(4, 3) + 3.0 - 2 * math.pi, abs=1e-6)
    assert goal_features((2.0, 2.0, 0.3), (2.0, 2.0))[0] == pytest.approx(1e-6)
    assert goal_features((0, 0, 0), (10, 0), goal_clip=2.0)[0] == 2.0
    np.testing.assert_allclose(wrap_angle([math.pi, -math.pi, 3 * math.pi, 0.1 - 2 * math.pi]),
                               [math.pi, math.pi, math.pi, 0.1])


def test_navigator_stack_and_step(exported):
    pol = Policy.load(exported["lstp"][1])
    nav = Navigator(pol)
    frames = [np.full(130, float(k + 1), np.float32) for k in range(7)]
    nav.push(frames[0])
    np.testing.assert_array_equal(nav.stack, np.full((5, 130), 1.0))  # first scan fills the stack
    pose, goal, vel = (0.5, -0.5, 0.25), (2.0, 1.0), (0.3, -0.2)
    for k in range(1, 7):
        v, w = nav.step(frames[k], pose, goal, vel)
    expected_stack = np.stack(frames[2:7])  # oldest first
    np.testing.assert_array_equal(nav.stack, expected_stack)
    ref = pol.act(expected_stack, goal_features(pose, goal), vel)
    assert (v, w) == ref
    nav.reset()
    nav.push(frames[3])
    np.testing.assert_array_equal(nav.stack, np.full((5, 130), 4.0))
    with pytest.raises(ValueError, match="130 beams"):
        nav.push(np.ones(129))


def test_navigator_spaced_stack(exported, tmp_path):
    """An export of a policy trained with ``lidar.frame_stride = 3`` says so in policy.json, and its
    Navigator stacks the frames pushed 12, 9, 6, 3 and 0 steps ago (the first one standing in for
    those not yet pushed), as NavEnv builds the observation."""
    cfg = CFG.override(lidar={"frame_stride": 3})
    d = export_policy("lstp", exported["lstp"][0], cfg, tmp_path / "s3", {"step": 1})
    spec = json.loads((d / "policy.json").read_text())
    assert spec["lidar"]["frames"] == 5 and spec["lidar"]["frame_stride"] == 3
    pol = Policy.load(d)
    assert pol.frame_stride == 3 and Policy.load(exported["lstp"][1]).frame_stride == 1
    nav = Navigator(pol)
    frames = [np.full(130, 0.1 * (k + 1), np.float32) for k in range(20)]
    for t, f in enumerate(frames):
        nav.push(f)
        want = np.stack([frames[max(0, t - j)] for j in (12, 9, 6, 3, 0)])
        np.testing.assert_array_equal(nav.stack, want)
    spec["lidar"]["frame_stride"] = 0
    (d / "policy.json").write_text(json.dumps(spec))
    with pytest.raises(ValueError, match="frame_stride = 0 must be"):
        Policy.load(d)


# ------------------------------------------------------------------------------------------
# the CLI (with a stand-in for lstp_jax.checkpoint: its contract is load(path) -> LoadedPolicy)
# ------------------------------------------------------------------------------------------
def test_cli_with_fake_checkpoint(exported, tmp_path, monkeypatch, capsys):
    from export.__main__ import main

    params = exported["cnn"][0]
    loaded = types.SimpleNamespace(policy="cnn", params=params, config=CFG,
                                   meta={"step": 77, "config_hash": "feedbeef"})
    seen = []
    fake = types.ModuleType("lstp_jax.checkpoint")
    fake.load = lambda p: seen.append(p) or loaded
    monkeypatch.setitem(sys.modules, "lstp_jax.checkpoint", fake)
    out = tmp_path / "pol"
    assert main([str(tmp_path / "ckpt"), "--out", str(out)]) == 0
    assert seen == [str(tmp_path / "ckpt")]
    assert "exported cnn" in capsys.readouterr().out
    spec = json.loads((out / "policy.json").read_text())
    assert spec["step"] == 77 and spec["config_hash"] == "feedbeef" and spec["policy"] == "cnn"
    scans, goal, vel = _inputs()
    v, w = Policy.load(out).act(scans, goal, vel)
    np.testing.assert_allclose(v, exported["cnn"][3], atol=1e-5)
    np.testing.assert_allclose(w, exported["cnn"][4], atol=1e-5)


def test_cli_real_checkpoint(tmp_path, capsys):
    """A tiny real orbax checkpoint (LSTP-Net with hidden 32, written by lstp_jax.checkpoint.save)
    -> python -m export -> runtime == Flax."""
    ckpt = pytest.importorskip("lstp_jax.checkpoint")
    from export.__main__ import main
    from lstp_jax.networks import network_kwargs

    kw = dict(network_kwargs(CFG), hidden=32)
    net = make_network("lstp", **kw)
    params = _random_params(net, 9)
    env_d = CFG.to_dict()
    meta = {"policy": "lstp", "net_kwargs": kw, "env_config": env_d, "step": 4096,
            "config_hash": ckpt.config_hash(env_d)}
    ckpt.save(tmp_path / "run", 3, params, None, meta)
    out = tmp_path / "exported"
    assert main([str(tmp_path / "run"), "--out", str(out)]) == 0
    spec = json.loads((out / "policy.json").read_text())
    assert spec["step"] == 4096 and spec["layers"]["hidden"] == 32
    assert spec["config_hash"] == config_hash(CFG) == ckpt.config_hash(env_d)
    scans, goal, vel = _inputs(4)
    mean, _, _ = jax.jit(net.apply)(params, scans, np.concatenate([goal, vel], 1))
    v, w = command_from_action(mean, CFG.robot.v_max, CFG.robot.w_max)
    v2, w2 = Policy.load(out).act(scans, goal, vel)
    np.testing.assert_allclose(v2, np.asarray(v), atol=1e-5)
    np.testing.assert_allclose(w2, np.asarray(w), atol=1e-5)
    capsys.readouterr()
    assert main([str(tmp_path / "nothing"), "--out", str(out)]) == 2
    assert "cannot load checkpoint" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["lstp", "cnn"])
def test_runtime_matches_flax_with_the_stall_input(tmp_path, name):
    """A policy trained with ``--stall-input``: policy.json says so, the numpy runtime reads the
    fifth state entry as the Flax network does (to 1e-5, stalls below and above ``stall_scale``), asks
    for it when it is missing and refuses it for a policy without it."""
    net = make_network(name, stall_input=True)
    params = _random_params(net, 12)
    d = export_policy(name, params, CFG, tmp_path / name, {"step": 1, "config_hash": "x"},
                      net_kwargs={"stall_input": True})
    spec = json.loads((d / "policy.json").read_text())
    assert spec["normalisation"]["stall_input"] is True and spec["normalisation"]["stall_scale"] == 10.0
    assert spec["lidar"]["stall_progress"] == CFG.lidar.stall_progress
    scans, goal, vel = _inputs(4, b=4)
    stall = np.array([0.0, 3.5, 9.0, 42.0], np.float32)
    mean, _, _ = jax.jit(net.apply)(params, scans, np.concatenate([goal, vel, stall[:, None]], 1))
    pol = Policy.load(d)
    np.testing.assert_allclose(pol.action_mean(scans, goal, vel, stall=stall), np.asarray(mean), atol=1e-5, rtol=0)
    v, w = pol.act(scans[1], goal[1], vel[1], stall=3.5)
    vb, wb = pol.act(scans, goal, vel, stall=stall)
    assert abs(v - vb[1]) < 1e-5 and abs(w - wb[1]) < 1e-5
    with pytest.raises(ValueError, match="reads the stall clock"):
        pol.act(scans, goal, vel)
    plain = Policy.load(export_policy(name, _random_params(make_network(name), 13), CFG, tmp_path / "plain",
                                      {"step": 1, "config_hash": "x"}))
    with pytest.raises(ValueError, match="no stall input"):
        plain.act(scans, goal, vel, stall=stall)


def test_stall_clock_and_navigator_keep_the_surrogates_clock():
    """``StallClock`` against ``lstp_jax.env``'s ``Observation.stall`` for the same motion (stand, then
    drive at the goal, single-5 without noise in evaluation mode), and ``Navigator`` restarting it at
    a new goal."""
    from export.runtime import StallClock
    from lstp_jax.env import NavEnv
    from lstp_jax.scenario import scene_from_dict
    cfg = preset("single-5").without_noise().eval_mode()
    scene = scene_from_dict({"arena": [8, 8], "obstacles": [],
                             "agents": [{"x": -2.0, "y": 0.0, "yaw": 0.0, "goal": [2.0, 0.0]}]}, cfg)
    env = NavEnv(cfg, scene)
    step = jax.jit(env.step_command)
    state, obs = env.reset(jax.random.PRNGKey(0))
    clock = StallClock(cfg.lidar.stall_progress, cfg.robot.dt)
    for t in range(120):
        dist = float(np.linalg.norm(np.asarray(state.goal[0], np.float64) - np.asarray(state.pos[0], np.float64)))
        assert abs(clock.update(dist) - float(obs.stall[0])) < 1e-6, t
        cmd = [[0.0, 0.0]] if t < 25 else [[0.7, 0.0]]
        state, obs, *_ = step(jax.random.PRNGKey(t), state, jnp.asarray(cmd, jnp.float32))
    nav_seen = []

    class Spy:
        frames, frame_stride, beams, goal_clip = CFG.lidar.frames, 1, CFG.lidar.beam_count, 4.0
        stall_input, stall_progress, control_dt = True, 0.1, 0.5

        def act(self, stack, feats, vel, stall=None):
            nav_seen.append(stall)
            return 0.0, 0.0

    nav = Navigator(Spy())
    frame = np.full(CFG.lidar.beam_count, 4.0, np.float32)
    for goal in ([3.0, 0.0], [3.0, 0.0], [3.0, 0.0], [0.0, 3.0]):
        nav.step(frame, (0.0, 0.0, 0.0), goal, (0.0, 0.0))
    assert nav_seen == [0.0, 0.5, 1.0, 0.0]  # standing: dt per step; a new goal restarts it
