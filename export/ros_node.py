"""ROS 1 node: an exported LSTP-Nav policy drives a differential-drive robot with a 2D LiDAR.

::

    python3 -m export.ros_node _policy:=DIR [_v_limit:=0.22 _w_limit:=2.84] [_rate:=15] ...

Runs on the system ``python3`` of Debian / Raspberry Pi OS with the Debian ROS 1 packages
(``python3-rospy``, ``python3-sensor-msgs``, ``python3-nav-msgs``, ``python3-geometry-msgs``)
and ``python3-numpy``: the policy is ``export.runtime`` (numpy only), no JAX.

Topics (names are private parameters)::

    ~scan_topic  /scan                    sensor_msgs/LaserScan      in
    ~odom_topic  /odom                    nav_msgs/Odometry          in  (pose + measured v, w)
    ~goal_topic  /move_base_simple/goal   geometry_msgs/PoseStamped  in  (RViz "2D Nav Goal")
    ~cmd_topic   /cmd_vel                 geometry_msgs/Twist        out (linear.x = v, angular.z = w)

Parameters (``_name:=value`` on the command line, or ``<param>`` in a launch file)::

    ~policy          (required) directory with policy.json + weights.npz (``python -m export``)
    ~rate            control rate in Hz (default: the policy's, 1 / policy.json's control_dt)
    ~arrival_radius  m (default: the training config's reward.arrival_radius, else 0.1)
    ~scan_timeout    s, a scan older than this stops the robot (default 0.5)
    ~odom_timeout    s, odometry older than this stops the robot (default 0.5)
    ~v_limit, ~w_limit  platform speed limits (m/s, rad/s; default: the trained v_max, w_max);
                     commands are scaled by limit / trained limit (``Policy.load``)
    ~angle_offset    rad, yaw of the LiDAR on the robot (default 0)
    ~trigger         "timer" (default): act at ~rate, each tick pushes the newest scan onto the
                     frame stack (the trained frame spacing is the control period, so a 5 Hz
                     scanner's frame is pushed ~3 times at 15 Hz); "scan": act once per
                     received scan (for a scanner running at the control rate; lowest latency)
    ~idle_zero_count zero Twists sent on becoming idle (no goal / arrived), default 3; then
                     the node is silent until a new goal (so that teleop can take over)

Stop rules (a zero Twist is published): no goal; arrival (the odometry position is within the
arrival radius of the goal; logged, the goal is then cleared); a stale or missing scan (every
tick while a goal is active); stale or missing odometry (idem); a scan that does not cover the
trained field of view (logged); shutdown. The goal is read as coordinates in the odometry frame
(no TF lookup; a goal whose ``frame_id`` differs from the odometry's is used as is, with a
warning). After a scan gap the frame stack starts afresh (the first new frame fills it).

The policy-side logic is ``NavCore`` (pure python, no ROS: tested without it); ``main`` is the
thin rospy wiring. ``ensure_rospy_path`` lets another Python of the same minor version (e.g. a
pyenv one) import the Debian packages' rospy.
"""
from __future__ import annotations

import math
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from export.runtime import Navigator, Policy, StallClock, goal_features, scan_to_frame

__all__ = ["NavCore", "Decision", "NodeParams", "ensure_rospy_path", "yaw_from_quaternion", "main",
           "DRIVING", "IDLE", "ARRIVED", "STALE_SCAN", "STALE_ODOM", "BAD_SCAN"]

ROS_DIST_PACKAGES = "/usr/lib/python3/dist-packages"

DRIVING, IDLE, ARRIVED, STALE_SCAN, STALE_ODOM, BAD_SCAN = (
    "driving", "idle", "arrived", "stale_scan", "stale_odom", "bad_scan")
"""``Decision.status`` values; every one but DRIVING is a stop."""


def ensure_rospy_path() -> bool:
    """Make ``import rospy`` work: True if it does.

    On the system ``python3`` the Debian packages are on the path already. Another CPython of
    the *same minor version* (e.g. pyenv's 3.11 beside Debian bookworm's 3.11) can use them
    too (rospy and the message modules are pure python; the few C extensions they pull in are
    built for that minor version): ``/usr/lib/python3/dist-packages`` is then *appended* to
    ``sys.path``, so this interpreter's own packages (numpy, ...) keep precedence.
    """
    try:
        import rospy  # noqa: F401
        return True
    except ImportError:
        pass
    minor = f"python3.{sys.version_info.minor}"
    if (sys.implementation.name != "cpython" or not Path(ROS_DIST_PACKAGES, "rospy").is_dir()
            or not Path("/usr/lib", minor).is_dir()):  # no Debian rospy, or another minor version
        return False
    if ROS_DIST_PACKAGES not in sys.path:
        sys.path.append(ROS_DIST_PACKAGES)
    try:
        import rospy  # noqa: F401,F811
        return True
    except ImportError:
        return False


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Yaw (rotation about z) of a unit quaternion."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


# ------------------------------------------------------------------------------------------
# the policy-side logic (no ROS)
# ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Decision:
    """What to do this tick: publish ``(v, w)`` if ``publish``; ``status`` says why."""

    v: float
    w: float
    status: str
    publish: bool
    distance: float | None = None  # to the goal, m (None without goal or odometry)

    @property
    def stopped(self) -> bool:
        return self.status != DRIVING


@dataclass
class _Odom:
    t: float
    x: float
    y: float
    yaw: float
    v: float
    w: float
    frame_id: str = ""


class NavCore:
    """Frame stack, goal features and stop rules of the node, independent of ROS.

    Feed it with ``on_scan`` / ``on_odom`` / ``on_goal`` (each with the receipt time ``now`` in
    seconds, any monotonic clock) and call ``tick(now)`` once per control step: the newest
    scan is pushed onto the (F, N) frame stack (oldest first, policy.json's ``frame_stride`` ticks
    apart; an empty stack is filled with the first frame, as ``export.runtime.Navigator`` does) and the policy acts on
    ``goal_features(pose, goal)`` and the measured ``(v, w)`` of the odometry, unless a stop
    rule applies. ``tick(now, act=False)`` only evaluates the stop rules (the watchdog of the
    scan-triggered mode). ``log(level, message)`` receives "info" / "warn" / "error" events.
    """

    def __init__(self, policy: Policy, arrival_radius: float = 0.1, scan_timeout: float = 0.5,
                 odom_timeout: float = 0.5, angle_offset: float = 0.0, idle_zero_count: int = 3,
                 log: Callable[[str, str], None] | None = None):
        if not arrival_radius > 0:
            raise ValueError(f"arrival_radius must be > 0 m, got {arrival_radius}")
        if not (scan_timeout > 0 and odom_timeout > 0):
            raise ValueError(f"timeouts must be > 0 s, got scan {scan_timeout}, odom {odom_timeout}")
        self.policy = policy
        self.arrival_radius = float(arrival_radius)
        self.scan_timeout = float(scan_timeout)
        self.odom_timeout = float(odom_timeout)
        self.angle_offset = float(angle_offset)
        self.idle_zero_count = int(idle_zero_count)
        self.log = log or (lambda level, msg: None)
        self._frames = Navigator(policy)  # the runtime's frame stack (filled by its first frame)
        self._stall = StallClock(policy.stall_progress, policy.control_dt)  # for --stall-input policies
        self._frame: np.ndarray | None = None
        self._scan_t: float | None = None
        self._scan_error: str | None = None
        self._odom: _Odom | None = None
        self.goal: tuple[float, float] | None = None
        self.goal_frame = ""
        self._goal_t = 0.0
        self._status = IDLE
        self._idle_zeros_left = 0  # nothing was moving before the first goal
        self.ticks = 0
        self.arrivals = 0

    # -- inputs ----------------------------------------------------------------------------
    def on_scan(self, now: float, ranges, angle_min: float, angle_increment: float,
                range_min: float, range_max: float) -> None:
        """A LaserScan (its fields) received at ``now``: converted to the trained frame."""
        p = self.policy
        try:
            frame = scan_to_frame(ranges, angle_min, angle_increment, range_min, range_max, beams=p.beams,
                                  fov=p.fov, max_range=p.max_range, angle_offset=self.angle_offset)
        except ValueError as e:
            if self._scan_error != str(e):
                self.log("error", f"unusable LaserScan: {e}")
            self._scan_error = str(e)
            self._frame, self._scan_t = None, None
            return
        self._scan_error = None
        self._frame, self._scan_t = frame, float(now)

    def on_odom(self, now: float, x: float, y: float, yaw: float, v: float, w: float,
                frame_id: str = "") -> None:
        """Odometry received at ``now``: pose (x, y, yaw) and measured (v, w)."""
        self._odom = _Odom(float(now), float(x), float(y), float(yaw), float(v), float(w), frame_id)

    def on_goal(self, now: float, x: float, y: float, frame_id: str = "") -> None:
        """A new goal (odometry-frame coordinates); replaces any current one."""
        self.goal = (float(x), float(y))
        self.goal_frame = frame_id
        self._goal_t = float(now)
        self._stall.reset()
        msg = f"new goal ({x:.2f}, {y:.2f})"
        odom_frame = self._odom.frame_id if self._odom is not None else ""
        if frame_id and odom_frame and frame_id.lstrip("/") != odom_frame.lstrip("/"):
            msg += (f"; WARNING: goal frame {frame_id!r} is not the odometry frame {odom_frame!r} and no TF "
                    f"is used: the goal is taken as odometry coordinates")
            self.log("warn", msg)
        else:
            self.log("info", msg)

    def cancel_goal(self) -> None:
        self.goal = None

    # -- the control step --------------------------------------------------------------------
    def _stop(self, status: str, distance: float | None = None) -> Decision:
        if status in (IDLE, ARRIVED):
            if status != self._status and self._status not in (IDLE, ARRIVED):
                self._idle_zeros_left = self.idle_zero_count
            publish = self._idle_zeros_left > 0
            self._idle_zeros_left = max(0, self._idle_zeros_left - 1)
        else:  # a stale input with an active goal: hold the robot every tick
            publish = True
            if status != self._status:
                self.log("warn", {STALE_SCAN: f"no scan for > {self.scan_timeout:.2f} s: stopping",
                                  STALE_ODOM: f"no odometry for > {self.odom_timeout:.2f} s: stopping",
                                  BAD_SCAN: "no usable scan: stopping"}[status])
        self._status = status
        return Decision(0.0, 0.0, status, publish, distance)

    def tick(self, now: float, act: bool = True) -> Decision:
        """One control step at time ``now``; ``act=False``: stop rules only (no frame push, no
        policy call; a Decision with status DRIVING and publish False when none applies)."""
        now = float(now)
        scan_fresh = self._scan_t is not None and now - self._scan_t <= self.scan_timeout
        odom_fresh = self._odom is not None and now - self._odom.t <= self.odom_timeout
        if act:
            self.ticks += 1
            if scan_fresh:
                self._frames.push(self._frame)
            else:
                self._frames.reset()  # after a gap the stack starts afresh
        if self.goal is None:
            return self._stop(IDLE)
        if not odom_fresh:
            return self._stop(STALE_ODOM)
        o = self._odom
        dist = math.hypot(self.goal[0] - o.x, self.goal[1] - o.y)
        if dist < self.arrival_radius:
            self.arrivals += 1
            self.log("info", f"arrived: goal ({self.goal[0]:.2f}, {self.goal[1]:.2f}) reached, distance "
                             f"{dist:.3f} m < arrival radius {self.arrival_radius:.3f} m, "
                             f"{now - self._goal_t:.1f} s after the goal was set")
            self.goal = None
            return self._stop(ARRIVED, dist)
        if not scan_fresh:
            return self._stop(BAD_SCAN if self._scan_error else STALE_SCAN, dist)
        if not act:
            return Decision(0.0, 0.0, DRIVING, False, dist)
        feats = goal_features((o.x, o.y, o.yaw), self.goal, self.policy.goal_clip)
        extra = {"stall": self._stall.update(dist)} if self.policy.stall_input else {}
        v, w = self.policy.act(self.stack, feats, np.array([o.v, o.w], np.float32), **extra)
        if self._status != DRIVING:
            self.log("info", f"driving to ({self.goal[0]:.2f}, {self.goal[1]:.2f}), distance {dist:.2f} m")
        self._status = DRIVING
        return Decision(v, w, DRIVING, True, dist)

    @property
    def stack(self) -> np.ndarray:
        """The current (F, N) frame stack, oldest first (a copy)."""
        return self._frames.stack

    def zero(self) -> Decision:
        """The shutdown command."""
        return Decision(0.0, 0.0, IDLE, True)


# ------------------------------------------------------------------------------------------
# the rospy wiring
# ------------------------------------------------------------------------------------------
@dataclass
class NodeParams:
    """The node's private parameters (see the module docstring)."""

    policy: str = ""
    scan_topic: str = "/scan"
    odom_topic: str = "/odom"
    goal_topic: str = "/move_base_simple/goal"
    cmd_topic: str = "/cmd_vel"
    rate: float | None = None
    arrival_radius: float | None = None
    scan_timeout: float = 0.5
    odom_timeout: float = 0.5
    v_limit: float | None = None
    w_limit: float | None = None
    angle_offset: float = 0.0
    trigger: str = "timer"
    idle_zero_count: int = 3

    @classmethod
    def from_rospy(cls, rospy) -> "NodeParams":
        """The private parameters (``~name``), converted to the fields' types."""
        p = cls()
        optional_floats = ("rate", "arrival_radius", "v_limit", "w_limit")
        for name in cls.__dataclass_fields__:
            default = getattr(p, name)
            val = rospy.get_param("~" + name, default)
            if name in optional_floats:
                val = None if val is None else float(val)
            elif val is not None:
                val = type(default)(val)
            setattr(p, name, val)
        return p


def load_core(p: NodeParams, log: Callable[[str, str], None]) -> tuple[NavCore, float]:
    """(NavCore, control rate in Hz) from the parameters; ValueError/OSError on a bad policy."""
    if not p.policy:
        raise ValueError("parameter ~policy (the exported policy directory) is required: _policy:=DIR")
    policy = Policy.load(p.policy, v_limit=p.v_limit, w_limit=p.w_limit)
    rate = p.rate if p.rate else 1.0 / float(policy.spec.get("control_dt") or 1.0 / 15.0)
    radius = p.arrival_radius
    if radius is None:
        radius = float(policy.spec.get("train_config", {}).get("reward", {}).get("arrival_radius", 0.1))
    if p.trigger not in ("timer", "scan"):
        raise ValueError(f"~trigger must be 'timer' or 'scan', got {p.trigger!r}")
    core = NavCore(policy, arrival_radius=radius, scan_timeout=p.scan_timeout, odom_timeout=p.odom_timeout,
                   angle_offset=p.angle_offset, idle_zero_count=p.idle_zero_count, log=log)
    return core, float(rate)


def main(argv: list[str] | None = None) -> int:
    if not ensure_rospy_path():
        print("error: cannot import rospy: install the Debian ROS 1 packages (apt-get install ros-core "
              "python3-rospy python3-sensor-msgs python3-geometry-msgs python3-nav-msgs python3-numpy) "
              "and run this with the system python3", file=sys.stderr)
        return 2
    import rospy
    from geometry_msgs.msg import PoseStamped, Twist
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import LaserScan

    # rospy's own SIGINT handler runs the shutdown hooks inside the signal handler, on the main
    # thread: if the signal lands while the main loop holds ``lock``, a hook that takes it deadlocks
    # and every later SIGINT is ignored (seen under load). So a signal only asks the loop to stop;
    # the loop sends the final zero Twist and then shuts rospy down itself.
    rospy.init_node("lstp_nav", argv=sys.argv if argv is None else argv, disable_signals=True)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    logf = {"info": rospy.loginfo, "warn": rospy.logwarn, "error": rospy.logerr}
    log = lambda level, msg: logf[level](msg)  # noqa: E731
    p = NodeParams.from_rospy(rospy)
    try:
        core, rate = load_core(p, log)
    except (OSError, ValueError, KeyError) as e:
        rospy.logfatal(f"cannot load the policy: {e}")
        return 2
    lock = threading.Lock()
    pub = rospy.Publisher(p.cmd_topic, Twist, queue_size=1)
    closing = threading.Event()

    def publish(d: Decision, final: bool = False) -> None:
        """Under ``lock``, so that nothing is sent after the final zero Twist."""
        if d.publish and (final or not closing.is_set()):
            t = Twist()
            t.linear.x, t.angular.z = float(d.v), float(d.w)
            pub.publish(t)

    def on_scan(m: LaserScan) -> None:
        with lock:
            core.on_scan(rospy.get_time(), m.ranges, m.angle_min, m.angle_increment, m.range_min, m.range_max)
            if p.trigger == "scan":
                publish(core.tick(rospy.get_time()))

    def on_odom(m: Odometry) -> None:
        q = m.pose.pose.orientation
        with lock:
            core.on_odom(rospy.get_time(), m.pose.pose.position.x, m.pose.pose.position.y,
                         yaw_from_quaternion(q.x, q.y, q.z, q.w), m.twist.twist.linear.x, m.twist.twist.angular.z,
                         m.header.frame_id)

    def on_goal(m: PoseStamped) -> None:
        with lock:
            core.on_goal(rospy.get_time(), m.pose.position.x, m.pose.position.y, m.header.frame_id)

    def send_final_zero() -> None:
        """Stop the robot: no other Twist after this zero one."""
        with lock:
            if closing.is_set():
                return
            closing.set()
            publish(core.zero(), final=True)
        time.sleep(0.2)  # let the publisher thread send it

    def on_shutdown() -> None:  # a client hook (rosnode kill, master gone): runs before rospy stops
        send_final_zero()         # the publishers; never on the main thread while it holds ``lock``

    rospy.on_shutdown(on_shutdown)
    rospy.Subscriber(p.scan_topic, LaserScan, on_scan, queue_size=1, tcp_nodelay=True)
    rospy.Subscriber(p.odom_topic, Odometry, on_odom, queue_size=1, tcp_nodelay=True)
    rospy.Subscriber(p.goal_topic, PoseStamped, on_goal, queue_size=1)
    pol = core.policy
    rospy.loginfo(f"lstp_nav: {pol.policy} policy from {p.policy}, {rate:.1f} Hz ({p.trigger}), "
                  f"limits v {pol.v_limit:.3f} m/s w {pol.w_limit:.3f} rad/s, arrival radius "
                  f"{core.arrival_radius:.3f} m, timeouts scan {core.scan_timeout:.2f} s odom "
                  f"{core.odom_timeout:.2f} s; {p.scan_topic} + {p.odom_topic} + {p.goal_topic} -> {p.cmd_topic}")
    r = rospy.Rate(rate)
    while not rospy.is_shutdown() and not stop.is_set():
        with lock:
            d = core.tick(rospy.get_time(), act=p.trigger == "timer")
            if p.trigger == "timer" or d.stopped:
                publish(d)
        try:
            r.sleep()
        except rospy.ROSInterruptException:
            break
    send_final_zero()
    rospy.signal_shutdown("interrupted" if stop.is_set() else "shut down")
    return 0


if __name__ == "__main__":
    sys.exit(main())
