"""ROS 1 node (``export.ros_node``): its pure-python core, the node against a live ROS master
(Twist == ``Policy.act`` on the same inputs, the stop rules), and the closed loop with the
PyBullet robot (``pybullet_check.ros_bridge``).

The ROS tests need the Debian packages (``ros-core python3-rospy python3-sensor-msgs
python3-geometry-msgs python3-nav-msgs python3-numpy``, installed by ``.ci/run``) and run the
node under the system ``/usr/bin/python3``; they skip, saying what is missing, where those
are not installed. The master runs on a free loopback port with ``ROS_IP=127.0.0.1``.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import xmlrpc.client
from pathlib import Path

import jax
import numpy as np
import pytest

from export.ros_node import (ARRIVED, DRIVING, IDLE, STALE_ODOM, STALE_SCAN, BAD_SCAN, NavCore,
                             yaw_from_quaternion)
from export.runtime import Policy, goal_features, scan_to_frame

ROOT = Path(__file__).resolve().parents[1]
SYSTEM_PY = "/usr/bin/python3"
ROS_IMPORTS = "rospy, sensor_msgs.msg, nav_msgs.msg, geometry_msgs.msg, numpy"
APT = "apt-get install ros-core python3-rospy python3-sensor-msgs python3-geometry-msgs python3-nav-msgs python3-numpy"


def _ros_missing() -> str | None:
    """Why the ROS tests cannot run here, or None."""
    if not os.access(SYSTEM_PY, os.X_OK):
        return f"no system python at {SYSTEM_PY}"
    if shutil.which("rosmaster") is None:
        return f"rosmaster not found: the Debian ROS 1 packages are not installed ({APT})"
    r = subprocess.run([SYSTEM_PY, "-c", f"import {ROS_IMPORTS}"], capture_output=True, text=True)
    if r.returncode != 0:
        last = (r.stderr.strip().splitlines() or ["?"])[-1]
        return f"{SYSTEM_PY} cannot import {ROS_IMPORTS} ({last}): {APT}"
    return None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _export(tmp_path_factory, name: str) -> Path:
    """checkpoints/NAME exported with ``python -m export`` (what a robot would get)."""
    out = tmp_path_factory.mktemp(f"policy_{name}")
    r = subprocess.run([sys.executable, "-m", "export", str(ROOT / "checkpoints" / name), "--out", str(out)],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return out


@pytest.fixture(scope="module")
def policy_dir(tmp_path_factory):
    """checkpoints/lstp, exported."""
    return _export(tmp_path_factory, "lstp")


@pytest.fixture(scope="module")
def policy(policy_dir):
    return Policy.load(policy_dir)


@pytest.fixture(scope="module")
def clockless_dir(tmp_path_factory):
    """checkpoints/lstp-a18 exported: a policy without the stall clock, whose Twist depends on the
    scans, odometry and goal alone (the live node's ticks since the goal are not known to the test;
    the stall path: test_core_keeps_the_stall_clock_for_a_stall_input_policy)."""
    return _export(tmp_path_factory, "lstp-a18")


@pytest.fixture(scope="module")
def ros_env(tmp_path_factory):
    """A ROS master on a free loopback port; yields the environment for its clients."""
    reason = _ros_missing()
    if reason:
        pytest.skip(reason)
    home = tmp_path_factory.mktemp("ros_home")
    for _ in range(3):
        port = _free_port()
        env = {k: v for k, v in os.environ.items() if not k.startswith("ROS_") and k != "PYTHONPATH"}
        env.update(ROS_MASTER_URI=f"http://127.0.0.1:{port}", ROS_IP="127.0.0.1", ROS_HOME=str(home),
                   ROS_LOG_DIR=str(home / "log"), PYTHONUNBUFFERED="1")
        log = open(home / f"master_{port}.log", "w")
        proc = subprocess.Popen(["rosmaster", "--core", "-p", str(port)], env=env, stdout=log,
                                stderr=subprocess.STDOUT, start_new_session=True)
        master = xmlrpc.client.ServerProxy(env["ROS_MASTER_URI"])
        deadline = time.monotonic() + 20
        up = False
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                master.getPid("/test")
                up = True
                break
            except OSError:
                time.sleep(0.1)
        if up:
            break
        proc.terminate()
        proc.wait(10)
    else:
        pytest.fail(f"rosmaster did not start: {(home / f'master_{port}.log').read_text()[-2000:]}")
    yield env
    os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
    log.close()


def _start_node(env, policy_dir, log_path, *params):
    args = [SYSTEM_PY, "-m", "export.ros_node", f"_policy:={policy_dir}", *params]
    return subprocess.Popen(args, cwd=ROOT, env=env, stdout=open(log_path, "w"), stderr=subprocess.STDOUT)


def _stop(proc, timeout=10):
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


# ------------------------------------------------------------------------------------------
# NavCore without ROS
# ------------------------------------------------------------------------------------------
def _lds(rng, n=360):
    return list(rng.uniform(0.2, 3.4, n))


def test_core_stack_goal_features_and_stop_rules(policy):
    logs = []
    core = NavCore(policy, arrival_radius=0.1, scan_timeout=0.3, odom_timeout=0.3,
                   log=lambda lvl, m: logs.append((lvl, m)))
    rng = np.random.default_rng(0)
    geo = dict(angle_min=0.0, angle_increment=2 * math.pi / 360, range_min=0.12, range_max=3.5)
    scans = [_lds(rng) for _ in range(7)]
    frames = [scan_to_frame(s, **geo, beams=policy.beams, fov=policy.fov, max_range=policy.max_range)
              for s in scans]
    # no goal: idle, nothing published (nothing moved before)
    core.on_scan(0.0, scans[0], **geo)
    core.on_odom(0.0, 0.5, -0.2, 0.3, 0.25, -0.4, "odom")
    d = core.tick(0.0)
    assert d.status == IDLE and not d.publish and d.v == d.w == 0.0
    core.on_goal(0.01, 2.0, 1.0, "odom")
    feats = goal_features((0.5, -0.2, 0.3), (2.0, 1.0), policy.goal_clip)
    for k in range(1, 7):  # the stack: the first frame fills it, then one push per tick
        core.on_scan(0.05 * k, scans[k], **geo)
        core.on_odom(0.05 * k, 0.5, -0.2, 0.3, 0.25, -0.4)
        d = core.tick(0.05 * k)
        hist = [frames[0]] * 5 + frames[1:k + 1]
        # the robot stands still: the stall clock (the shipped policy reads it) is one control step more per tick
        extra = {"stall": (k - 1) * policy.control_dt} if policy.stall_input else {}
        want = policy.act(np.stack(hist[-5:]), feats, np.array([0.25, -0.4], np.float32), **extra)
        assert d.status == DRIVING and d.publish
        np.testing.assert_allclose((d.v, d.w), want, atol=1e-6)
        np.testing.assert_array_equal(core.stack, np.stack(hist[-5:]))
    assert d.distance == pytest.approx(math.hypot(1.5, 1.2))
    # a scan older than the timeout: zero every tick; then the stack starts afresh
    core.on_odom(0.6, 0.5, -0.2, 0.3, 0.25, -0.4)
    for t in (0.62, 0.7):
        d = core.tick(t)
        assert d.status == STALE_SCAN and d.publish and (d.v, d.w) == (0.0, 0.0)
    assert sum("no scan" in m for _, m in logs) == 1
    core.on_scan(0.71, scans[3], **geo)
    d = core.tick(0.72)
    assert d.status == DRIVING
    np.testing.assert_array_equal(core.stack, np.stack([frames[3]] * 5))
    # stale odometry
    core.on_scan(1.2, scans[3], **geo)
    d = core.tick(1.2)
    assert d.status == STALE_ODOM and d.publish
    # a scan that misses the trained field of view: logged, treated as no scan
    core.on_odom(1.25, 0.5, -0.2, 0.3, 0.0, 0.0)
    core.on_scan(1.25, [1.0] * 90, angle_min=0.0, angle_increment=math.radians(1.0), range_min=0.1, range_max=3.5)
    d = core.tick(1.25)
    assert d.status == BAD_SCAN and d.publish and any(lvl == "error" and "field of view" in m for lvl, m in logs)
    # arrival: logged once, goal cleared, idle_zero_count zeros, then silence
    core.on_scan(1.3, scans[2], **geo)
    core.on_odom(1.3, 1.95, 0.96, 0.3, 0.2, 0.0)
    d = core.tick(1.3)  # 0.064 m from the goal
    assert d.status == ARRIVED and d.publish and d.distance < 0.1 and core.goal is None
    assert sum("arrived" in m for _, m in logs) == 1
    assert [core.tick(1.3 + 0.05 * i).publish for i in range(1, 6)] == [True, True, False, False, False]
    assert yaw_from_quaternion(0.0, 0.0, math.sin(0.35), math.cos(0.35)) == pytest.approx(0.7)


# ------------------------------------------------------------------------------------------
# the node against a live master
# ------------------------------------------------------------------------------------------
def _window(twists, t0, t1):
    return [(v, w) for t, v, w in twists if t0 <= t < t1]


def test_node_twist_equals_policy_and_stops(ros_env, clockless_dir, tmp_path):
    """tests/ros_probe.py plays phases of scans / odometry / goals; every Twist the node sent
    is checked against Policy.act on the frame stack those scans make, and the stop rules."""
    policy = Policy.load(clockless_dir)
    assert not policy.stall_input
    node = _start_node(ros_env, clockless_dir, tmp_path / "node.log", "_scan_timeout:=0.3", "_odom_timeout:=0.3",
                       "_idle_zero_count:=3")
    try:
        probe = subprocess.run([SYSTEM_PY, str(ROOT / "tests" / "ros_probe.py"), "--node-pid", str(node.pid),
                                "--out", str(tmp_path / "probe.json")], cwd=ROOT, env=ros_env,
                               capture_output=True, text=True, timeout=120)
        assert probe.returncode == 0, probe.stdout + probe.stderr + (tmp_path / "node.log").read_text()
        # the probe's last phase interrupted it: that one SIGINT must end it. (Before the node
        # handled signals itself, rospy ran its shutdown hook inside the signal handler; a SIGINT
        # that landed while the main loop held the node's lock deadlocked it, and under load the
        # suite saw the node run on after two SIGINTs.)
        node.wait(30)
    finally:
        _stop(node)
    log = (tmp_path / "node.log").read_text()
    assert node.returncode == 0, log
    rec = json.loads((tmp_path / "probe.json").read_text())
    twists = rec["twists"]
    phases = {name: (t, rec["phases"][i + 1][1]) for i, (name, t) in enumerate(rec["phases"][:-1])}
    frames = {k: scan_to_frame(s["ranges"], s["angle_min"], s["angle_increment"], s["range_min"], s["range_max"],
                               beams=policy.beams, fov=policy.fov, max_range=policy.max_range)
              for k, s in rec["scans"].items()}
    x, y, yaw, v, w = rec["odom"]["drive"]
    feats = goal_features((x, y, yaw), rec["goal"], policy.goal_clip)
    vel = np.array([v, w], np.float32)

    def expect(*stack):
        return np.array(policy.act(np.stack([frames[k] for k in stack]), feats, vel))

    a5 = expect(*"AAAAA")
    assert a5[0] > 0.05  # a moving command, not a stop
    close = lambda got, want: np.allclose(got, want, atol=1e-4, rtol=0)  # noqa: E731

    def nonzero(ws):
        return [g for g in ws if g != (0.0, 0.0)]

    # steady scan A: every Twist = act(A x 5)
    t0, t1 = phases["A"]
    ws = _window(twists, t0 + 0.6, t1)
    assert len(ws) >= 6 and all(close(g, a5) for g in ws), (ws[:3], a5, log[-3000:])
    # scan A -> B: the stack shifts one frame per tick, oldest first
    t0, t1 = phases["B"]
    cands = [expect(*("A" * (5 - k) + "B" * k)) for k in range(6)]
    ks = []
    for g in _window(twists, t0, t1):
        match = [k for k, c in enumerate(cands) if close(g, c)]
        assert match, (g, cands)
        ks.append(match[0])
    assert ks == sorted(ks) and ks[-1] == 5 and len(set(ks)) >= 3, ks  # intermediate stacks seen
    def stops_then_resumes(stale, logged, resume, min_resumed):
        """After the 0.3 s timeout a zero Twist every tick (and the reason logged); once the input
        is back, act(A x 5) again."""
        t0, t1 = phases[stale]
        ws = _window(twists, t0 + 0.45, t1)
        assert len(ws) >= 8 and all(g == (0.0, 0.0) for g in ws), ws
        assert logged in log
        t0, t1 = phases[resume]
        ws = nonzero(_window(twists, t0, t1))
        assert len(ws) >= min_resumed and all(close(g, a5) for g in ws), ws

    # no scan, then scans back: the stack restarts filled with the new frame
    stops_then_resumes("stale_scan", "no scan for", "resume", 8)
    # no odometry, then odometry back
    stops_then_resumes("stale_odom", "no odometry for", "resume_odom", 5)
    # arrival: logged, _idle_zero_count (3) zero Twists, then silence (the goal is cleared); the
    # publisher's queue of 1 may drop one on a loaded machine
    t0, t1 = phases["arrive"]
    ws = _window(twists, t0, t1)
    first_zero = next(i for i, g in enumerate(ws) if g == (0.0, 0.0))
    assert 1 <= len(ws[first_zero:]) <= 3 and set(ws[first_zero:]) == {(0.0, 0.0)}, ws
    assert "arrived: goal (2.00, 1.00) reached" in log
    # a new goal: driving again
    t0, t1 = phases["new_goal"]
    ws = nonzero(_window(twists, t0, t1))
    assert len(ws) >= 5 and all(close(g, a5) for g in ws), ws
    # shutdown (SIGINT): the last Twist is a zero one, sent after the interrupt
    t0, _ = phases["shutdown"]
    assert twists[-1][1:] == [0.0, 0.0] and twists[-1][0] > t0, twists[-3:]


# ------------------------------------------------------------------------------------------
# closed loop: the same node drives the PyBullet robot through pybullet_check.ros_bridge
# ------------------------------------------------------------------------------------------
def test_closed_loop_pybullet_reaches_goal(ros_env, policy_dir, tmp_path):
    """The node (system python3) drives the PyBullet TurtleBot3-like robot (the bridge, in this
    Python with the Debian rospy appended to its path) around a cylinder to a goal 5 m away."""
    pytest.importorskip("pybullet")
    probe = subprocess.run([sys.executable, "-c", "import sys; from export.ros_node import ensure_rospy_path; "
                            "sys.exit(0 if ensure_rospy_path() else 1)"], cwd=ROOT, capture_output=True)
    if probe.returncode != 0:
        pytest.skip(f"this Python ({sys.version.split()[0]}) cannot import the Debian rospy (another minor "
                    f"version than the system python3?): the bridge needs both pybullet and rospy")
    node = _start_node(ros_env, policy_dir, tmp_path / "node.log")
    try:
        r = subprocess.run([sys.executable, "-m", "pybullet_check.ros_bridge", "--send-goal", "--timeout", "40",
                            "--result", str(tmp_path / "bridge.json")], cwd=ROOT, env=ros_env,
                           capture_output=True, text=True, timeout=120)
    finally:
        _stop(node)
    log = (tmp_path / "node.log").read_text()
    assert r.returncode == 0, r.stdout + r.stderr + log
    res = json.loads((tmp_path / "bridge.json").read_text())
    assert res["reached"] and not res["collided"], {k: v for k, v in res.items() if k != "trajectory"}
    assert res["final_distance"] < 0.2 and res["commands"] > 20
    assert "arrived: goal (2.50, 0.30) reached" in log
    traj = np.array(res["trajectory"])
    assert np.hypot(traj[:, 1], traj[:, 2] - 0.15).min() > 0.5 + 0.18  # went around the cylinder


def test_core_keeps_the_stall_clock_for_a_stall_input_policy(tmp_path):
    """A policy exported from a ``--stall-input`` network: ``NavCore`` passes it the stall clock, one
    control step (policy.json's ``control_dt``) more per tick while the robot stands, restarted by a
    new goal, and the command is the runtime's for that clock."""
    from export import export_policy
    from lstp_jax.config import preset
    from lstp_jax.networks import init_params, make_network
    cfg = preset("single-30").override(robot={"dt": 1.0 / 15.0})
    net = make_network("lstp", stall_input=True, hidden=16)
    params = init_params(net, jax.random.key(3))
    pol = Policy.load(export_policy("lstp", params, cfg, tmp_path / "p", {"step": 1, "config_hash": "x"},
                                    net_kwargs={"stall_input": True, "hidden": 16}))
    seen = []

    class Spy(Policy):
        def act(self, frames, goal, vel, stall=None):
            seen.append(stall)
            return super().act(frames, goal, vel, stall=stall)

    spy = Spy(pol.spec, dict(np.load(tmp_path / "p" / "weights.npz")))
    core = NavCore(spy, arrival_radius=0.1, scan_timeout=0.3, odom_timeout=0.3)
    geo = dict(angle_min=0.0, angle_increment=2 * math.pi / 360, range_min=0.12, range_max=3.5)
    scan = _lds(np.random.default_rng(1))
    core.on_goal(0.0, 2.0, 1.0, "odom")
    for k in range(4):
        core.on_scan(0.05 * k, scan, **geo)
        core.on_odom(0.05 * k, 0.5, -0.2, 0.3, 0.0, 0.0)
        d = core.tick(0.05 * k)
    assert seen == pytest.approx([0.0, 1 / 15, 2 / 15, 3 / 15])
    want = pol.act(core.stack, goal_features((0.5, -0.2, 0.3), (2.0, 1.0), pol.goal_clip), np.zeros(2, np.float32),
                   stall=3 / 15)
    np.testing.assert_allclose((d.v, d.w), want, atol=1e-6)
    core.on_goal(0.3, 1.0, 1.0, "odom")
    core.on_scan(0.3, scan, **geo)
    core.on_odom(0.3, 0.5, -0.2, 0.3, 0.0, 0.0)
    core.tick(0.3)
    assert seen[-1] == 0.0
