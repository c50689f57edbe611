"""The PyBullet robot as a ROS 1 robot: LiDAR + odometry out, ``/cmd_vel`` in.

::

    python -m pybullet_check.ros_bridge [--scenario scene.json] [--send-goal] [--result out.json]

Builds a ``BulletWorld`` (one robot, a scenario file's scene or the built-in ``DEFAULT_SCENE``),
steps it in real time at ``--hz`` (physics at 240 Hz under it), and on every step publishes

* ``/scan`` (``sensor_msgs/LaserScan``, frame ``base_scan``): the PyBullet LiDAR, by default as
  a TurtleBot3 LDS-01 reports it (``--lidar lds``: 360 readings, 0..2pi counter-clockwise from
  the heading, 1 degree apart, no return = inf) so the node's LaserScan adapter resamples it
  to the trained beams; ``--lidar trained`` publishes the trained beams as they are;
  ``--scan-hz`` publishes it less often (the LDS-01 runs at 5 Hz);
* ``/odom`` (``nav_msgs/Odometry``, ``odom`` -> ``base_footprint``): the true pose and the
  measured body velocity (v, w) of the simulated robot;

and applies the newest ``/cmd_vel`` Twist (``linear.x``, ``angular.z``) as the wheel targets,
as a TurtleBot3 base does (clipped to the world config's limits; a command older than
``--cmd-timeout`` is replaced by zero, like a base's watchdog). ``--send-goal`` publishes the
scene's goal on ``/move_base_simple/goal`` once the node subscribes.

It ends when the robot has come to rest within ``--done-radius`` of the goal after driving
(or on a collision, or after ``--timeout`` s) and writes ``--result`` JSON: reached, final and
smallest distance to the goal, collided, time, commands received, the trajectory.

Python: pybullet is in the project's (pyenv) Python, rospy in Debian's system python3. Both are
CPython 3.11 on Debian bookworm, so this module imports the Debian rospy into the project's
Python (``export.ros_node.ensure_rospy_path`` appends ``/usr/lib/python3/dist-packages`` to
``sys.path``, after the project's own packages, so its numpy 2 stays the one used); with another
minor version that is refused and this exits with a message.
"""
from __future__ import annotations

import json
import math
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Optional

import numpy as np

from export.ros_node import ensure_rospy_path

DEFAULT_SCENE = {
    "arena": [8, 8],
    "obstacles": [{"shape": "cylinder", "x": 0.0, "y": 0.15, "yaw": 0.0},
                  {"shape": "cube", "x": 1.2, "y": -1.6, "yaw": 0.4},
                  {"shape": "sphere", "x": -1.0, "y": 1.8, "yaw": 0.0}],
    "agents": [{"x": -2.5, "y": 0.0, "yaw": 0.0, "goal": [2.5, 0.3]}],
}
"""A start and a goal 5 m apart with a cylinder on the straight line between them."""


def lds_angles() -> np.ndarray:
    """TurtleBot3 LDS-01 reading angles: 0..359 degrees counter-clockwise from the heading."""
    return np.arange(360) * (2.0 * math.pi / 360)


@dataclass(frozen=True)
class RosBridgeConfig:
    """``python -m pybullet_check.ros_bridge``: every field is a flag."""

    scenario: Optional[Path] = None
    """scenario JSON (one agent); None: DEFAULT_SCENE"""
    hz: float = 30.0
    """simulation / odometry rate, real time"""
    scan_hz: Optional[float] = None
    """scan rate (None: every step)"""
    lidar: Literal["lds", "trained"] = "lds"
    """the published scan: the TurtleBot3 LDS-01's 360 readings, or the trained LiDAR's beams"""
    noise: bool = False
    """the surrogate's LiDAR noise on the scans"""
    send_goal: bool = False
    """publish the scene's goal once the node listens"""
    cmd_timeout: float = 0.5
    """s; older commands count as zero"""
    done_radius: float = 0.3
    """m; at rest within it ends the run"""
    timeout: float = 60.0
    """s of simulated (= wall) time"""
    result: Optional[Path] = None
    """write the outcome as JSON"""
    seed: int = 0
    """seed of the scan noise"""


def main(argv: list[str] | None = None) -> int:
    from lstp_jax.cli import parse
    args = parse(RosBridgeConfig, argv, prog="python -m pybullet_check.ros_bridge", description=__doc__.splitlines()[0])

    if not ensure_rospy_path():
        print("error: cannot import rospy (Debian python3-rospy for this Python's minor version): "
              "see the README section 'Running on a TurtleBot3'", file=sys.stderr)
        return 2
    import rospy
    from geometry_msgs.msg import PoseStamped, Twist
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import LaserScan

    from lstp_jax.config import preset
    from lstp_jax.scenario import load_scenario, scene_from_dict

    from .world import BulletWorld

    cfg = preset("single-5").override(robot={"dt": 1.0 / args.hz})
    if not args.noise:
        cfg = cfg.without_noise()
    if args.scenario:
        scene, cfg = load_scenario(args.scenario, cfg)
    else:
        scene = scene_from_dict(DEFAULT_SCENE, cfg)
    if scene.start_pos.shape[0] != 1:
        print(f"error: the bridge drives one robot; the scene has {scene.start_pos.shape[0]}", file=sys.stderr)
        return 2
    world = BulletWorld(scene, cfg)
    lid = cfg.lidar
    if args.lidar == "lds":
        world.lidar.angles = lds_angles()
        angle_min, angle_inc = 0.0, 2.0 * math.pi / 360
    else:
        angle_min, angle_inc = -lid.fov / 2, lid.fov / (lid.beam_count - 1)
    goal = np.asarray(scene.goal, np.float64)[0]
    rng = np.random.default_rng(args.seed)

    rospy.init_node("pybullet_bridge", disable_signals=True)
    cmd_lock = threading.Lock()
    latest = {"cmd": (0.0, 0.0), "t": -math.inf, "count": 0}

    def on_cmd(m: Twist) -> None:
        with cmd_lock:
            latest["cmd"] = (m.linear.x, m.angular.z)
            latest["t"] = time.monotonic()
            latest["count"] += 1

    rospy.Subscriber("/cmd_vel", Twist, on_cmd, queue_size=1, tcp_nodelay=True)
    scan_pub = rospy.Publisher("/scan", LaserScan, queue_size=1, tcp_nodelay=True)
    odom_pub = rospy.Publisher("/odom", Odometry, queue_size=1, tcp_nodelay=True)
    goal_pub = rospy.Publisher("/move_base_simple/goal", PoseStamped, queue_size=1, latch=True)

    scan = LaserScan()
    scan.header.frame_id = "base_scan"
    scan.angle_min, scan.angle_increment = angle_min, angle_inc
    scan.angle_max = angle_min + angle_inc * (len(world.lidar.angles) - 1)
    scan.range_min, scan.range_max = float(world.lidar.start), float(lid.max_range)
    scan.scan_time = 1.0 / (args.scan_hz or args.hz)
    odom = Odometry()
    odom.header.frame_id, odom.child_frame_id = "odom", "base_footprint"

    def publish(pos, yaw, vw, with_scan: bool) -> None:
        stamp = rospy.Time.now()
        o = odom
        o.header.stamp = stamp
        o.pose.pose.position.x, o.pose.pose.position.y = float(pos[0]), float(pos[1])
        o.pose.pose.orientation.z, o.pose.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
        o.twist.twist.linear.x, o.twist.twist.angular.z = float(vw[0]), float(vw[1])
        odom_pub.publish(o)
        if with_scan:
            z = world.scan(rng if args.noise else None, pos=pos[None], yaw=np.array([yaw]))[0]
            scan.header.stamp = stamp
            scan.ranges = np.where(z >= lid.max_range - 1e-6, np.inf, z).astype(np.float32).tolist()
            scan_pub.publish(scan)

    if args.send_goal:
        t_wait = time.monotonic()
        while goal_pub.get_num_connections() == 0 and time.monotonic() - t_wait < 30:
            time.sleep(0.05)
        g = PoseStamped()
        g.header.frame_id, g.header.stamp = "odom", rospy.Time.now()
        g.pose.position.x, g.pose.position.y = float(goal[0]), float(goal[1])
        g.pose.orientation.w = 1.0
        goal_pub.publish(g)

    period = 1.0 / args.hz
    scan_every = max(1, int(round(args.hz / args.scan_hz))) if args.scan_hz else 1
    traj, outcome = [], "timeout"
    min_dist, rest_steps, moved, collided, k = math.inf, 0, False, False, 0
    t_start = time.monotonic()
    next_t = t_start
    try:
        while time.monotonic() - t_start < args.timeout:
            pos, yaw = world.poses()
            _, vw = world.velocities(yaw)
            publish(pos[0], float(yaw[0]), vw[0], with_scan=k % scan_every == 0)
            dist = float(np.linalg.norm(goal - pos[0]))
            min_dist = min(min_dist, dist)
            traj.append([round(time.monotonic() - t_start, 3), *np.round(pos[0], 4).tolist(), round(float(yaw[0]), 4)])
            if world.in_contact()[0]:
                collided, outcome = True, "collision"
                break
            moving = abs(vw[0][0]) > 0.02 or abs(vw[0][1]) > 0.05
            moved |= moving
            rest_steps = rest_steps + 1 if (moved and not moving) else 0
            if dist < args.done_radius and rest_steps * period >= 1.0:
                outcome = "reached"
                break
            with cmd_lock:
                cmd = latest["cmd"] if time.monotonic() - latest["t"] <= args.cmd_timeout else (0.0, 0.0)
            next_t += period
            world.step(np.array([cmd], np.float64))
            k += 1
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                next_t = time.monotonic()  # fell behind: no catch-up burst
    finally:
        pos, yaw = world.poses()
        world.close()
        rospy.signal_shutdown("bridge done")
    result = {"outcome": outcome, "reached": outcome == "reached", "collided": collided,
              "final_distance": float(np.linalg.norm(goal - pos[0])), "min_distance": min_dist,
              "time_s": time.monotonic() - t_start, "steps": k, "commands": latest["count"],
              "goal": goal.tolist(), "trajectory": traj}
    print(f"bridge: {outcome}, final distance {result['final_distance']:.3f} m (min {min_dist:.3f}), "
          f"{result['time_s']:.1f} s, {k} steps, {latest['count']} commands")
    if args.result:
        args.result.write_text(json.dumps(result))
    return 0 if outcome == "reached" else 1


if __name__ == "__main__":
    sys.exit(main())
