"""Latency of the ROS node (``export.ros_node``) from a LaserScan to the Twist it causes.

    python benchmarks/ros_latency.py [--policy DIR] [--trials 500] [--timer-trials 60] [--json OUT]

Starts a ROS master on a free loopback port and the node under the system ``/usr/bin/python3``
(as on the robot), and plays its peer from this process (the Debian rospy, imported through
``export.ros_node.ensure_rospy_path``): odometry at 30 Hz, a goal far away, and LDS-01-like
scans (360 readings, 1 degree), each a new random one. Times are ``time.perf_counter`` in this
process from just before ``publish(scan)`` to the receipt of the Twist, so they include both
TCPROS hops on loopback, the node's ``scan_to_frame`` and ``Policy.act``, and rospy's threads.

* ``scan`` trigger (``_trigger:=scan``): the node acts in the scan callback. One scan at a
  time; the latency of each = its Twist's arrival.
* ``timer`` trigger (the default, ``_rate`` = the policy's 15 Hz): the node acts on its own
  clock on the newest scan, so a scan waits for the next tick (uniform in [0, 1/rate)). Each
  trial holds one scan until the stack is uniform (0.45 s + a random fraction of a tick, so
  that scans arrive at uniformly random phases of the node's clock), then publishes a new one; the
  latency = the first Twist that differs from the steady one.
* ``compute``: ``NavCore.on_scan`` + ``tick`` in this process, no ROS (the part of the
  above that is the node's own work; this Python's numpy, not the system one).

Policy: ``--policy DIR`` (exported) or ``checkpoints/lstp`` exported to a temporary folder.
Prints a table (median, p99, max in ms); ``--json OUT`` writes the numbers.
"""
from __future__ import annotations

import math
import os
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import xmlrpc.client
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from export.ros_node import NavCore, ensure_rospy_path  # noqa: E402
from export.runtime import Policy  # noqa: E402
from lstp_jax.cli import parse  # noqa: E402

SYSTEM_PY = "/usr/bin/python3"


def _pct(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, max(0, int(math.ceil(q / 100 * len(xs))) - 1))]


def _row(name, lat_s, note=""):
    ms = [x * 1e3 for x in lat_s]
    return {"mode": name, "trials": len(ms), "median_ms": statistics.median(ms), "p99_ms": _pct(ms, 99),
            "max_ms": max(ms), "mean_ms": statistics.fmean(ms), "note": note}


def _scans(rng, n):
    out = []
    for _ in range(n):
        r = rng.uniform(0.25, 3.4, 360).astype(np.float32)
        r[rng.uniform(size=360) < 0.1] = np.inf
        out.append(r.tolist())
    return out


def compute_latency(policy: Policy, trials: int, rng) -> list[float]:
    core = NavCore(policy, arrival_radius=0.1)
    core.on_odom(0.0, 0.0, 0.0, 0.0, 0.3, 0.1)
    core.on_goal(0.0, 3.0, 1.0)
    scans = _scans(rng, 64)
    inc = 2 * math.pi / 360
    out = []
    for i in range(trials + 20):
        t0 = time.perf_counter()
        core.on_scan(0.0, scans[i % 64], 0.0, inc, 0.12, 3.5)
        core.tick(0.0)
        if i >= 20:
            out.append(time.perf_counter() - t0)
    return out


class Peer:
    """The node's environment: odometry + goal publishers, a Twist subscriber."""

    def __init__(self, rospy, msgs):
        PoseStamped, Twist, Odometry, LaserScan = msgs
        self.rospy = rospy
        self.cond = threading.Condition()
        self.twists: list[tuple[float, float, float]] = []
        rospy.Subscriber("/cmd_vel", Twist, self._on_twist, queue_size=100, tcp_nodelay=True)
        self.scan_pub = rospy.Publisher("/scan", LaserScan, queue_size=1, tcp_nodelay=True)
        self.odom_pub = rospy.Publisher("/odom", Odometry, queue_size=1, tcp_nodelay=True)
        self.goal_pub = rospy.Publisher("/move_base_simple/goal", PoseStamped, queue_size=1, latch=True)
        self.scan = LaserScan()
        self.scan.angle_min, self.scan.angle_increment = 0.0, 2 * math.pi / 360
        self.scan.angle_max = 2 * math.pi * 359 / 360
        self.scan.range_min, self.scan.range_max = 0.12, 3.5
        self.odom = Odometry()
        self.odom.header.frame_id = "odom"
        self.odom.pose.pose.orientation.w = 1.0
        self.odom.twist.twist.linear.x, self.odom.twist.twist.angular.z = 0.3, 0.1
        self.goal = PoseStamped()
        self.goal.header.frame_id = "odom"
        self.goal.pose.position.x, self.goal.pose.position.y = 3.0, 1.0
        self.goal.pose.orientation.w = 1.0
        self._stop = threading.Event()
        threading.Thread(target=self._odom_loop, daemon=True).start()

    def _on_twist(self, m):
        with self.cond:
            self.twists.append((time.perf_counter(), m.linear.x, m.angular.z))
            self.cond.notify_all()

    def _odom_loop(self):
        while not self._stop.is_set():
            self.odom.header.stamp = self.rospy.Time.now()
            self.odom_pub.publish(self.odom)
            time.sleep(1 / 30)

    def connect(self, timeout=30.0):
        t0 = time.monotonic()
        while not all(p.get_num_connections() for p in (self.scan_pub, self.odom_pub, self.goal_pub)):
            if time.monotonic() - t0 > timeout:
                raise RuntimeError("the node did not subscribe")
            time.sleep(0.05)
        time.sleep(0.5)
        self.goal_pub.publish(self.goal)

    def publish_scan(self, ranges):
        self.scan.header.stamp = self.rospy.Time.now()
        self.scan.ranges = ranges
        t = time.perf_counter()
        self.scan_pub.publish(self.scan)
        return t

    def wait_twist(self, after: float, pred=lambda v, w: True, timeout=2.0):
        deadline = time.perf_counter() + timeout
        with self.cond:
            while True:
                for t, v, w in self.twists:
                    if t >= after and pred(v, w):
                        return t, v, w
                left = deadline - time.perf_counter()
                if left <= 0:
                    return None
                self.cond.wait(left)

    def close(self):
        self._stop.set()


def run_mode(peer, trigger, trials, rng, master_env, policy_dir, rate):
    args = [SYSTEM_PY, "-m", "export.ros_node", f"_policy:={policy_dir}", f"_trigger:={trigger}",
            "_scan_timeout:=5.0", f"__name:=lstp_nav_{trigger}"]
    if trigger == "timer":
        args.append(f"_rate:={rate}")
    node = subprocess.Popen(args, cwd=ROOT, env=master_env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        peer.connect()
        scans = _scans(rng, 64)
        lat, misses = [], 0
        if trigger == "scan":
            peer.publish_scan(scans[-1])
            time.sleep(0.3)
            for i in range(trials + 10):
                t0 = peer.publish_scan(scans[i % 63])
                got = peer.wait_twist(t0)
                if got is None:
                    misses += 1
                elif i >= 10:
                    lat.append(got[0] - t0)
                time.sleep(0.01)
                with peer.cond:
                    peer.twists.clear()
        else:
            for i in range(trials + 2):
                peer.publish_scan(scans[i % 63])
                # > 5 ticks (the stack holds this scan only), plus a random part of a tick so
                # that the next scan lands at a uniformly random phase of the node's clock
                time.sleep(0.45 + rng.uniform(0.0, 1.0 / rate))
                with peer.cond:
                    last = peer.twists[-1][1:] if peer.twists else None
                    peer.twists.clear()
                t0 = peer.publish_scan(scans[(i + 1) % 63])
                got = peer.wait_twist(t0, pred=lambda v, w: (v, w) != last)
                if got is None:
                    misses += 1
                elif i >= 2:
                    lat.append(got[0] - t0)
        return lat, misses
    finally:
        node.send_signal(signal.SIGINT)
        try:
            node.wait(10)
        except subprocess.TimeoutExpired:
            node.kill()


@dataclass(frozen=True)
class RosLatencyConfig:
    """``python benchmarks/ros_latency.py``: every field is a flag."""

    policy: Optional[Path] = None
    """exported policy directory (None: export checkpoints/lstp)"""
    trials: int = 500
    """scan-triggered trials"""
    timer_trials: int = 60
    """timer-triggered trials (0.5 s each)"""
    rate: Optional[float] = None
    """node rate for the timer mode (None: the policy's)"""
    json: Optional[Path] = None
    """write the numbers as JSON here"""


def main(argv=None) -> int:
    args = parse(RosLatencyConfig, argv, prog="python benchmarks/ros_latency.py", description=__doc__.splitlines()[0])
    if not ensure_rospy_path() or shutil.which("rosmaster") is None or not os.access(SYSTEM_PY, os.X_OK):
        print("error: needs the Debian ROS 1 packages (see README 'Running on a TurtleBot3')", file=sys.stderr)
        return 2
    import rospy
    from geometry_msgs.msg import PoseStamped, Twist
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import LaserScan

    tmp = Path(tempfile.mkdtemp(prefix="ros_latency_"))
    policy_dir = args.policy
    if policy_dir is None:
        policy_dir = tmp / "policy"
        subprocess.run([sys.executable, "-m", "export", str(ROOT / "checkpoints" / "lstp"), "--out", str(policy_dir)],
                       cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
    policy = Policy.load(policy_dir)
    rate = args.rate or 1.0 / float(policy.spec.get("control_dt") or 1 / 15)
    rng = np.random.default_rng(0)

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {k: v for k, v in os.environ.items() if not k.startswith("ROS_") and k != "PYTHONPATH"}
    env.update(ROS_MASTER_URI=f"http://127.0.0.1:{port}", ROS_IP="127.0.0.1", ROS_HOME=str(tmp),
               ROS_LOG_DIR=str(tmp / "log"))
    master = subprocess.Popen(["rosmaster", "--core", "-p", str(port)], env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, start_new_session=True)
    rows, misses = [], {}
    try:
        proxy = xmlrpc.client.ServerProxy(env["ROS_MASTER_URI"])
        for _ in range(200):
            try:
                proxy.getPid("/bench")
                break
            except OSError:
                time.sleep(0.1)
        os.environ.update({k: env[k] for k in ("ROS_MASTER_URI", "ROS_IP", "ROS_HOME", "ROS_LOG_DIR")})
        rospy.init_node("lstp_latency_bench", disable_signals=True)
        peer = Peer(rospy, (PoseStamped, Twist, Odometry, LaserScan))
        lat, misses["scan"] = run_mode(peer, "scan", args.trials, rng, env, policy_dir, 0)
        rows.append(_row("scan trigger", lat, "scan -> Twist, ROS both ways"))
        if args.timer_trials > 0:
            lat, misses["timer"] = run_mode(peer, "timer", args.timer_trials, rng, env, policy_dir, rate)
            rows.append(_row(f"timer trigger ({rate:.0f} Hz)", lat, "+ wait for the next tick"))
        rows.append(_row("compute only", compute_latency(policy, args.trials, rng),
                         "NavCore.on_scan + tick, no ROS"))
        peer.close()
        rospy.signal_shutdown("done")
    finally:
        os.killpg(master.pid, signal.SIGTERM)
        master.wait(10)
        shutil.rmtree(tmp, ignore_errors=True)

    from benchmarks.common import markdown_table, write_json
    print(f"ROS node latency, LaserScan -> Twist ({policy.policy} policy, LDS-01-like 360-reading scans; "
          f"load {os.getloadavg()[0]:.2f})")
    print(markdown_table(rows, ["mode", "trials", "median_ms", "p99_ms", "max_ms", "note"],
                         ["mode", "trials", "median ms", "p99 ms", "max ms", ""]))
    if any(misses.values()):
        print(f"(no Twist within 2 s: {misses})")
    if args.json:
        write_json(args.json, {"benchmark": "ros_latency", "policy": policy.policy, "rows": rows, "misses": misses})
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
