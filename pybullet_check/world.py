"""A surrogate ``Scene`` rebuilt as a PyBullet (DIRECT mode) rigid-body world.

* Ground: a static plane, friction 1.0.
* Static obstacles placed so the LiDAR plane (``RobotParams.lidar_height``, 0.15 m) cuts their
  full 2D footprint (SPEC §4):

  ========  ============================================================================
  sphere    GEOM_SPHERE r 0.5 centred AT the LiDAR height (its widest circle is the plane)
  cube      GEOM_BOX 1 x 1 x 1 m standing on the ground, rotated by the footprint yaw
  capsule   GEOM_CAPSULE r 0.5, cylinder length 2 m, lying flat (axis horizontal along the
            footprint's local x) with its axis AT the LiDAR height: the plane cuts the 3 x 1 m
            stadium
  cylinder  GEOM_CYLINDER r 0.5, length 1 m, upright on the ground
  wall      GEOM_BOX of the footprint's half-extents, 1 m tall, on the ground
  ========  ============================================================================

  Upright cylinders are closed 256-sided triangle-mesh prisms (static concave trimesh; vertices on
  radius r / sqrt(cos(pi/256)), so the polygon stays within 0.01 mm of the circle) rather than
  GEOM_CYLINDER: Bullet's GJK ray test against a GEOM_CYLINDER costs about 2 ms per cylinder per
  1300-ray batch (measured; 8x a box or a sphere, and collision-filter masks do not skip it because
  pybullet's batch ray test filters after the narrow phase), the BVH ray test of a mesh is cheap.

  The sphere and the capsule dip below the ground plane (static bodies do not collide with each
  other); their widest section is in the scan plane, so a robot (an upright cylinder spanning
  the plane) first touches them exactly where the 2D footprints say.
* Robots: the generated URDF of ``pybullet_check.robot`` at the scene's start poses, settled on
  the ground for ``settle_steps`` physics steps with the wheels held, then put back exactly at
  the start (x, y, yaw) at rest. Linear and angular damping are set to 0 on every link (Bullet's
  default is 0.04).
* Time: ``physics_hz`` = 240 Hz steps, ``round(dt * 240)`` of them per control step (4 at 60 Hz);
  Bullet's ``numSubSteps`` is not used (it would multiply the motor force limit).
* Friction: pyramid (``enableConeFriction=0``). Bullet's default cone friction puts a spurious
  radial friction force on sphere wheels when the robot turns in place, and the wheels then slip
  by up to 30 % of the rim speed while accelerating (measured); the pyramid model keeps them
  rolling and the torque limit then acts as the per-wheel rim-acceleration limit it is meant to be.
* Wheels: VELOCITY_CONTROL with ``forces`` = the torque limit passed explicitly on every call
  (the default limit is huge); targets = (v -+ w L/2) / r of the clipped command.
* Finished agents freeze (SPEC §6, evaluation): wheel targets 0 and a JOINT_FIXED constraint
  to the world at the current pose (max force 1e4 N), so they become static disks that the
  others see and can bump into.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as pb

from lstp_jax.config import SHAPES, Config
from lstp_jax.types import WALL_SHAPE_ID, Scene

from .lidar import BulletLidar
from .robot import BACK_CASTER, FRONT_CASTER, LEFT_WHEEL, RIGHT_WHEEL, RobotParams, urdf_path

OBSTACLE_HEIGHT = 1.0  # m: cube edge, cylinder length, wall height
CYLINDER_SIDES = 256  # sides of the triangle-mesh prism of an upright cylinder

def _prism(radius: float, height: float, sides: int = CYLINDER_SIDES) -> tuple[list, list]:
    """Vertices and triangle indices of a closed regular prism about the z axis."""
    # circumscribed radius R with mean distance to the circle ~ r: R = r / cos(pi/n)^(1/2)
    rr = radius / math.sqrt(math.cos(math.pi / sides))
    a = [2 * math.pi * (i + 0.5) / sides for i in range(sides)]
    v = ([[rr * math.cos(t), rr * math.sin(t), -height / 2] for t in a]
         + [[rr * math.cos(t), rr * math.sin(t), height / 2] for t in a] + [[0, 0, -height / 2], [0, 0, height / 2]])
    idx = []
    n = sides
    for i in range(n):
        j = (i + 1) % n
        idx += [i, j, n + j, i, n + j, n + i, 2 * n, j, i, 2 * n + 1, n + i, n + j]
    return v, idx


@dataclass
class SceneArrays:
    """A scene as plain numpy arrays (valid obstacles only)."""

    shape: np.ndarray  # (M,) int
    pos: np.ndarray  # (M, 2)
    yaw: np.ndarray  # (M,)
    half: np.ndarray  # (M, 2)
    radius: np.ndarray  # (M,)
    start_pos: np.ndarray  # (A, 2)
    start_yaw: np.ndarray  # (A,)
    goal: np.ndarray  # (A, 2)

    @staticmethod
    def from_scene(scene: Scene) -> "SceneArrays":
        o = scene.obstacles
        valid = np.asarray(o.valid, bool)
        f = lambda a: np.asarray(a, np.float64)[valid]
        return SceneArrays(shape=np.asarray(o.shape)[valid].astype(int), pos=f(o.pos), yaw=f(o.yaw),
                           half=f(o.half), radius=f(o.radius),
                           start_pos=np.asarray(scene.start_pos, np.float64),
                           start_yaw=np.asarray(scene.start_yaw, np.float64),
                           goal=np.asarray(scene.goal, np.float64))


def yaw_of(quat) -> float:
    x, y, z, w = quat
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class BulletWorld:
    """One scene in its own PyBullet DIRECT client. ``close()`` (or use as a context manager)."""

    def __init__(self, scene: Scene | SceneArrays, config: Config, params: RobotParams = RobotParams(),
                 physics_hz: float = 240.0, settle_steps: int = 24, solver_iterations: int = 50):
        self.config = config
        self.params = params
        self.scene = scene if isinstance(scene, SceneArrays) else SceneArrays.from_scene(scene)
        dt = config.robot.dt
        self.substeps = max(1, int(round(dt * physics_hz)))
        self.physics_dt = dt / self.substeps
        self.cid = pb.connect(pb.DIRECT)
        c = self.cid
        pb.resetSimulation(physicsClientId=c)
        pb.setPhysicsEngineParameter(fixedTimeStep=self.physics_dt, numSubSteps=0,
                                     numSolverIterations=solver_iterations,
                                     deterministicOverlappingPairs=1, enableConeFriction=0,
                                     physicsClientId=c)
        pb.setGravity(0, 0, -9.81, physicsClientId=c)
        plane = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=c)
        self.ground = pb.createMultiBody(0, plane, physicsClientId=c)
        pb.changeDynamics(self.ground, -1, lateralFriction=params.ground_friction, physicsClientId=c)
        self.obstacle_ids = self._build_obstacles()
        self.robot_ids = self._build_robots(settle_steps)
        self.num_agents = len(self.robot_ids)
        self.frozen = np.zeros(self.num_agents, bool)
        self._constraints: dict[int, int] = {}
        self._targets = np.zeros((self.num_agents, 2))
        self.lidar = BulletLidar(config.lidar, params)

    # -- construction ---------------------------------------------------------------------------
    def _build_obstacles(self) -> list[int]:
        c, s, zl = self.cid, self.scene, self.params.lidar_height
        ids = []
        for k in range(len(s.shape)):
            sid, (x, y), yaw = int(s.shape[k]), s.pos[k], float(s.yaw[k])
            hx, hy = s.half[k]
            r = float(s.radius[k])
            name = SHAPES[sid] if sid < len(SHAPES) else ("wall" if sid == WALL_SHAPE_ID else None)
            if name == "sphere" or (name is None and hx == 0 and r > 0):
                col = pb.createCollisionShape(pb.GEOM_SPHERE, radius=r, physicsClientId=c)
                z, orn = zl, pb.getQuaternionFromEuler([0, 0, yaw])
            elif name == "cylinder":
                v, idx = _prism(r, OBSTACLE_HEIGHT)
                col = pb.createCollisionShape(pb.GEOM_MESH, vertices=v, indices=idx,
                                              flags=pb.GEOM_FORCE_CONCAVE_TRIMESH, physicsClientId=c)
                z, orn = OBSTACLE_HEIGHT / 2, pb.getQuaternionFromEuler([0, 0, yaw])
            elif name == "capsule" or (r > 0 and hx > 0):
                col = pb.createCollisionShape(pb.GEOM_CAPSULE, radius=r, height=2 * float(hx), physicsClientId=c)
                # capsule axis is local z: pitch it onto x, then yaw it
                z, orn = zl, pb.getQuaternionFromEuler([0, math.pi / 2, yaw])
            else:  # cube, wall or any plain box
                col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[float(hx), float(hy), OBSTACLE_HEIGHT / 2],
                                              physicsClientId=c)
                z, orn = OBSTACLE_HEIGHT / 2, pb.getQuaternionFromEuler([0, 0, yaw])
            b = pb.createMultiBody(0, col, basePosition=[float(x), float(y), z], baseOrientation=orn,
                                   physicsClientId=c)
            ids.append(b)
        return ids

    def _build_robots(self, settle_steps: int) -> list[int]:
        c, p, s = self.cid, self.params, self.scene
        path = urdf_path(p)
        ids = []
        for i in range(len(s.start_pos)):
            x, y = s.start_pos[i]
            b = pb.loadURDF(path, [float(x), float(y), p.wheel_radius],
                            pb.getQuaternionFromEuler([0, 0, float(s.start_yaw[i])]),
                            flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=c)
            for link in (-1, LEFT_WHEEL, RIGHT_WHEEL, FRONT_CASTER, BACK_CASTER):
                pb.changeDynamics(b, link, linearDamping=0.0, angularDamping=0.0, physicsClientId=c)
            for link in (LEFT_WHEEL, RIGHT_WHEEL):
                pb.changeDynamics(b, link, lateralFriction=p.wheel_friction, rollingFriction=0.0,
                                  spinningFriction=0.0, physicsClientId=c)
            for link in (FRONT_CASTER, BACK_CASTER):
                pb.changeDynamics(b, link, lateralFriction=0.0, rollingFriction=0.0, spinningFriction=0.0,
                                  physicsClientId=c)
            ids.append(b)
        self.robot_ids = ids
        self.num_agents = len(ids)
        self._targets = np.zeros((len(ids), 2))
        self.frozen = np.zeros(len(ids), bool)
        self._apply_targets()
        for _ in range(settle_steps):
            pb.stepSimulation(physicsClientId=c)
        for i, b in enumerate(ids):  # back to the exact start pose, at rest, settled height
            (_, _, z), _ = pb.getBasePositionAndOrientation(b, physicsClientId=c)
            x, y = s.start_pos[i]
            pb.resetBasePositionAndOrientation(b, [float(x), float(y), z],
                                               pb.getQuaternionFromEuler([0, 0, float(s.start_yaw[i])]),
                                               physicsClientId=c)
            pb.resetBaseVelocity(b, [0, 0, 0], [0, 0, 0], physicsClientId=c)
            for j in (LEFT_WHEEL, RIGHT_WHEEL):
                pb.resetJointState(b, j, 0.0, 0.0, physicsClientId=c)
        return ids

    # -- control --------------------------------------------------------------------------------
    def _apply_targets(self) -> None:
        f = self.params.wheel_torque
        for i, b in enumerate(self.robot_ids):
            pb.setJointMotorControlArray(b, [LEFT_WHEEL, RIGHT_WHEEL], pb.VELOCITY_CONTROL,
                                         targetVelocities=[float(self._targets[i, 0]), float(self._targets[i, 1])],
                                         forces=[f, f], physicsClientId=self.cid)

    def set_commands(self, cmd: np.ndarray) -> None:
        """Wheel targets from physical commands (A, 2) = (v, w), clipped to the robot limits."""
        rb = self.config.robot
        cmd = np.asarray(cmd, np.float64).reshape(self.num_agents, 2)
        v = np.clip(cmd[:, 0], 0.0, rb.v_max)
        w = np.clip(cmd[:, 1], -rb.w_max, rb.w_max)
        half = 0.5 * self.params.wheel_separation * w
        t = np.stack([v - half, v + half], -1) / self.params.wheel_radius
        self._targets = np.where(self.frozen[:, None], 0.0, t)
        self._apply_targets()

    def step(self, cmd: np.ndarray | None = None) -> None:
        """One control step: set the wheel targets, then ``substeps`` physics steps."""
        if cmd is not None:
            self.set_commands(cmd)
        for _ in range(self.substeps):
            pb.stepSimulation(physicsClientId=self.cid)

    def freeze(self, i: int) -> None:
        """Make robot ``i`` a static disk where it is (wheel targets 0 + a fixed constraint)."""
        if self.frozen[i]:
            return
        b, c = self.robot_ids[i], self.cid
        self.frozen[i] = True
        self._targets[i] = 0.0
        pos, orn = pb.getBasePositionAndOrientation(b, physicsClientId=c)
        cons = pb.createConstraint(b, -1, -1, -1, pb.JOINT_FIXED, [0, 0, 0], [0, 0, 0], pos,
                                   childFrameOrientation=orn, physicsClientId=c)
        pb.changeConstraint(cons, maxForce=1e4, physicsClientId=c)
        pb.resetBaseVelocity(b, [0, 0, 0], [0, 0, 0], physicsClientId=c)
        self._constraints[i] = cons
        self._apply_targets()

    # -- state ----------------------------------------------------------------------------------
    def poses(self) -> tuple[np.ndarray, np.ndarray]:
        """(pos (A, 2), yaw (A,)) of the robots' base (COM = geometric centre in x, y)."""
        pos = np.zeros((self.num_agents, 2))
        yaw = np.zeros(self.num_agents)
        for i, b in enumerate(self.robot_ids):
            p, q = pb.getBasePositionAndOrientation(b, physicsClientId=self.cid)
            pos[i] = p[0], p[1]
            yaw[i] = yaw_of(q)
        return pos, yaw

    def heights(self) -> np.ndarray:
        return np.array([pb.getBasePositionAndOrientation(b, physicsClientId=self.cid)[0][2]
                         for b in self.robot_ids])

    def velocities(self, yaw: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(world-frame linear velocity (A, 2), measured [v, w] (A, 2)) from the base velocity."""
        if yaw is None:
            yaw = self.poses()[1]
        vxy = np.zeros((self.num_agents, 2))
        vw = np.zeros((self.num_agents, 2))
        for i, b in enumerate(self.robot_ids):
            lin, ang = pb.getBaseVelocity(b, physicsClientId=self.cid)
            vxy[i] = lin[0], lin[1]
            vw[i] = lin[0] * math.cos(yaw[i]) + lin[1] * math.sin(yaw[i]), ang[2]
        return vxy, vw

    def wheel_rates(self) -> np.ndarray:
        """Wheel joint angular speeds (A, 2) rad/s."""
        out = np.zeros((self.num_agents, 2))
        for i, b in enumerate(self.robot_ids):
            st = pb.getJointStates(b, [LEFT_WHEEL, RIGHT_WHEEL], physicsClientId=self.cid)
            out[i] = st[0][1], st[1][1]
        return out

    def in_contact(self) -> np.ndarray:
        """(A,) bool: robot touches (penetration < 0) an obstacle or another robot (not the ground)."""
        out = np.zeros(self.num_agents, bool)
        for i, b in enumerate(self.robot_ids):
            for cp in pb.getContactPoints(bodyA=b, physicsClientId=self.cid):
                if cp[2] != self.ground and cp[2] != b and cp[8] < 0.0:
                    out[i] = True
                    break
        return out

    def contacts(self) -> list[dict | None]:
        """Per robot, its deepest contact (penetration < 0) with an obstacle or another robot (the
        contacts ``in_contact`` tests), or None: ``{"kind": "robot" | "obstacle", "index"`` (the
        other robot's index, or the obstacle's position in ``obstacle_ids``, i.e. among the
        scene's valid footprints), ``"depth"`` (m, > 0), ``"point"`` (x, y of the contact on
        this robot), ``"normal"`` (x, y, unit, from the other body towards this robot)``}``."""
        robot_of = {b: i for i, b in enumerate(self.robot_ids)}
        obstacle_of = {b: k for k, b in enumerate(self.obstacle_ids)}
        out: list[dict | None] = []
        for b in self.robot_ids:
            best = None
            for cp in pb.getContactPoints(bodyA=b, physicsClientId=self.cid):
                other = cp[2]
                if other == self.ground or other == b or cp[8] >= 0.0:
                    continue
                if best is None or cp[8] < best[8]:
                    best = cp
            if best is None:
                out.append(None)
                continue
            other = best[2]
            kind, idx = ("robot", robot_of[other]) if other in robot_of else ("obstacle", obstacle_of.get(other, -1))
            out.append({"kind": kind, "index": int(idx), "depth": float(-best[8]),
                        "point": (float(best[5][0]), float(best[5][1])),
                        "normal": (float(best[7][0]), float(best[7][1]))})
        return out

    def scan(self, rng: np.random.Generator | None = None, pos=None, yaw=None) -> np.ndarray:
        """LiDAR scans (A, B) of every robot (one rayTestBatch); noisy when ``rng`` is given."""
        if pos is None or yaw is None:
            pos, yaw = self.poses()
        z = self.lidar.scan(self.cid, pos, yaw)
        return z if rng is None else self.lidar.noisy(z, rng)

    def place(self, pos: np.ndarray, yaw: np.ndarray) -> None:
        """Teleport the robots to (pos (A, 2), yaw (A,)) at rest (for tests and replays)."""
        c = self.cid
        for i, b in enumerate(self.robot_ids):
            (_, _, z), _ = pb.getBasePositionAndOrientation(b, physicsClientId=c)
            pb.resetBasePositionAndOrientation(b, [float(pos[i][0]), float(pos[i][1]), z],
                                               pb.getQuaternionFromEuler([0, 0, float(yaw[i])]), physicsClientId=c)
            pb.resetBaseVelocity(b, [0, 0, 0], [0, 0, 0], physicsClientId=c)
        pb.performCollisionDetection(physicsClientId=c)  # refresh the broad phase for ray tests

    # -- misc -----------------------------------------------------------------------------------
    def close(self) -> None:
        if self.cid is not None and pb.isConnected(self.cid):
            pb.disconnect(self.cid)
        self.cid = None

    def __enter__(self) -> "BulletWorld":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):  # pragma: no cover
        try:
            self.close()
        except Exception:
            pass
