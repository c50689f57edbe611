"""Scripted ROS peer of ``tests/test_ros.py``: plays synthetic scans, odometry and goals to
``export.ros_node`` in timed phases and records every Twist it publishes.

Runs under the system ``python3`` (Debian rospy + numpy), started by the test::

    /usr/bin/python3 tests/ros_probe.py --node-pid PID --out result.json

Writes JSON: the scans it sent (``scans``: name -> {ranges, angle_min, angle_increment,
range_min, range_max}), the odometry states and goals, ``phases`` [(name, t_start)] and
``twists`` [(t, v, w)] (receipt times, ``time.monotonic``); the test checks them against
``Policy.act``. The last phase interrupts the node (SIGINT) to check the shutdown stop.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import threading
import time

import numpy as np
import rospy
from geometry_msgs.msg import PoseStamped, Twist
from nav_msgs.msg import Odometry
from sensor_msgs.msg import LaserScan

SCAN_HZ = 20.0
ODOM_HZ = 30.0
GOAL = (2.0, 1.0)
ODOM = {"drive": (0.5, -0.2, 0.3, 0.3, 0.2), "near": (1.96, 0.97, 0.3, 0.0, 0.0)}  # x, y, yaw, v, w
# (phase, seconds, scan name or None, odometry name or None, action at the start)
PHASES = [
    ("A", 1.2, "A", "drive", "goal"),
    ("B", 1.2, "B", "drive", None),
    ("stale_scan", 1.2, None, "drive", None),
    ("resume", 1.0, "A", "drive", None),
    ("stale_odom", 1.2, "A", None, None),
    ("resume_odom", 0.8, "A", "drive", None),
    ("arrive", 1.2, "A", "near", None),
    ("new_goal", 1.0, "A", "drive", "goal_late"),  # after the odometry left the old goal
    ("shutdown", 1.5, "A", "drive", "sigint"),
]


def make_scans() -> dict:
    """Two LDS-01-like scans (360 readings, 0..2pi counter-clockwise, 1 degree), with gaps."""
    rng = np.random.default_rng(7)
    out = {}
    for name in ("A", "B"):
        r = rng.uniform(0.25, 3.4, 360)
        r[rng.uniform(size=360) < 0.1] = float("inf")  # no return
        r[rng.uniform(size=360) < 0.03] = 0.0  # invalid reading
        f32 = lambda x: float(np.float32(x))  # noqa: E731  (LaserScan's fields are float32)
        out[name] = {"ranges": [f32(x) for x in r], "angle_min": 0.0, "angle_increment": f32(2 * math.pi / 360),
                     "range_min": f32(0.12), "range_max": 3.5}
    return out


def _scan_msg(s: dict) -> LaserScan:
    m = LaserScan()
    m.header.frame_id = "base_scan"
    m.angle_min = s["angle_min"]
    m.angle_increment = s["angle_increment"]
    m.angle_max = s["angle_min"] + s["angle_increment"] * (len(s["ranges"]) - 1)
    m.range_min, m.range_max = s["range_min"], s["range_max"]
    m.ranges = s["ranges"]
    return m


def _odom_msg(o) -> Odometry:
    x, y, yaw, v, w = o
    m = Odometry()
    m.header.frame_id, m.child_frame_id = "odom", "base_footprint"
    m.pose.pose.position.x, m.pose.pose.position.y = x, y
    m.pose.pose.orientation.z, m.pose.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
    m.twist.twist.linear.x, m.twist.twist.angular.z = v, w
    return m



def _publish_due(now, next_t, hz, msgs, which, pub):
    """Publish ``msgs[which]`` (stamped now) when its period is due; returns the next due time."""
    if now < next_t:
        return next_t
    if which is not None:
        m = msgs[which]
        m.header.stamp = rospy.Time.now()
        pub.publish(m)
    return max(next_t + 1.0 / hz, now)

def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--node-pid", type=int, required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--connect-timeout", type=float, default=30.0)
    args = ap.parse_args()
    rospy.init_node("lstp_probe", disable_signals=True)
    scans = make_scans()
    twists: list = []
    lock = threading.Lock()

    def on_twist(m: Twist) -> None:
        with lock:
            twists.append((time.monotonic(), m.linear.x, m.angular.z))

    rospy.Subscriber("/cmd_vel", Twist, on_twist, queue_size=100, tcp_nodelay=True)
    scan_pub = rospy.Publisher("/scan", LaserScan, queue_size=1, tcp_nodelay=True)
    odom_pub = rospy.Publisher("/odom", Odometry, queue_size=1, tcp_nodelay=True)
    goal_pub = rospy.Publisher("/move_base_simple/goal", PoseStamped, queue_size=1)
    t0 = time.monotonic()
    while not all(p.get_num_connections() > 0 for p in (scan_pub, odom_pub, goal_pub)):
        if time.monotonic() - t0 > args.connect_timeout:
            print("probe: the node did not subscribe in time", file=sys.stderr)
            return 3
        time.sleep(0.05)
    time.sleep(0.3)  # the node's /cmd_vel publisher -> our subscriber
    scan_msgs = {k: _scan_msg(v) for k, v in scans.items()}
    odom_msgs = {k: _odom_msg(v) for k, v in ODOM.items()}
    goal = PoseStamped()
    goal.header.frame_id = "odom"
    goal.pose.position.x, goal.pose.position.y = GOAL
    goal.pose.orientation.w = 1.0

    phases = []
    next_scan = next_odom = time.monotonic()
    for name, dur, scan, odom, action in PHASES:
        start = time.monotonic()
        phases.append((name, start))
        if action == "goal":
            goal.header.stamp = rospy.Time.now()
            goal_pub.publish(goal)
        elif action == "sigint":
            os.kill(args.node_pid, signal.SIGINT)
        late_goal = action == "goal_late"
        while (now := time.monotonic()) < start + dur:
            if late_goal and now >= start + 0.2:
                late_goal = False
                goal.header.stamp = rospy.Time.now()
                goal_pub.publish(goal)
            next_scan = _publish_due(now, next_scan, SCAN_HZ, scan_msgs, scan, scan_pub)
            next_odom = _publish_due(now, next_odom, ODOM_HZ, odom_msgs, odom, odom_pub)
            time.sleep(0.002)
    phases.append(("end", time.monotonic()))
    with lock:
        rec = list(twists)
    with open(args.out, "w") as f:
        json.dump({"scans": scans, "odom": ODOM, "goal": GOAL, "phases": phases, "twists": rec}, f)
    rospy.signal_shutdown("done")
    return 0


if __name__ == "__main__":
    sys.exit(main())
