"""The PyBullet robot: a generated URDF of the surrogate's disk robot on TurtleBot3-Burger wheels.

Geometry (base frame = the midpoint of the wheel axle, z up, x forward)::

    body     upright cylinder, radius 0.18 m (SPEC §2), from 0.012 m to 0.20 m above the ground;
             the LiDAR plane (``lidar_height`` = 0.15 m) cuts it at its full radius
    wheels   two SPHERES of radius 0.033 m at y = +-0.08 m (separation 0.16 m), continuous joints
             about y. Spheres, not cylinders: a cylinder touches the ground at a rim edge.
    casters  two frictionless spheres (radius 0.01 m) at x = +-0.12 m touching the ground,
             fixed joints (lateral, rolling and spinning friction 0).

Mass 1.0 kg in all. The base's inertial frame is at the link origin (COM on the axle midpoint at
wheel-axle height), so ``getBasePositionAndOrientation`` (which returns the COM pose) returns the
geometric centre of the disk in x, y.

Inertia: the total yaw inertia about the axle midpoint is set to ``I_zz = M L^2 / 4``
(6.4e-3 kg m^2, radius of gyration 8 cm: the mass of a TurtleBot-class base sits near its centre;
the TurtleBot3 Burger URDF has 2.0e-3 kg m^2 for 0.83 kg). With that value the mass matrix is
diagonal in wheel coordinates: each wheel's rim sees the same effective mass (M/4 + I_zz/L^2 +
I_spin/r^2 = 0.51 kg) whether the robot drives straight or turns in place, so a per-wheel torque
limit is a per-wheel rim-acceleration limit -- exactly the surrogate's actuator model
(``DynamicsConfig.wheel_accel_max``). The wheel torque limit (``wheel_torque``, 0.10 N m,
passed explicitly as ``forces`` to every VELOCITY_CONTROL call) gives about 6 m/s^2 of rim
acceleration, the surrogate's default; wheel-ground friction 1.0 leaves margin before slip.
"""
from __future__ import annotations

import hashlib
import os
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path


@dataclass(frozen=True)
class RobotParams:
    """Physical parameters of the PyBullet robot (defaults: SPEC §10 / TurtleBot3 Burger)."""

    body_radius: float = 0.18  # m, the surrogate's disk
    body_bottom: float = 0.012  # m above the ground
    body_top: float = 0.20  # m above the ground
    lidar_height: float = 0.15  # m above the ground: the scan plane
    wheel_radius: float = 0.033  # m (TurtleBot3 Burger)
    wheel_separation: float = 0.16  # m (TurtleBot3 Burger)
    wheel_mass: float = 0.03  # kg each
    caster_radius: float = 0.01  # m
    caster_x: float = 0.12  # m, front and back
    caster_mass: float = 0.02  # kg each
    total_mass: float = 1.0  # kg
    wheel_torque: float = 0.10  # N m, explicit VELOCITY_CONTROL force limit per wheel
    wheel_friction: float = 1.0  # lateral friction of the wheels (x ground's 1.0)
    ground_friction: float = 1.0
    lidar_section_radius: float | None = None  # m; None: the body is one cylinder (the default)
    """An experiment switch: the robot's cross-section at the LiDAR plane, as the OTHER robots'
    LiDAR sees it. When set, the body is two cylinders: ``body_radius`` from ``body_bottom`` to
    ``lidar_height - section_half_height`` (what the robots and obstacles collide with) and a
    turret of this radius up to ``body_top`` (what the scan plane cuts). None: one cylinder of
    ``body_radius`` (the surrogate's disk at every height, the harness as documented)."""
    section_half_height: float = 0.03  # m below the LiDAR plane where the turret starts

    @property
    def base_mass(self) -> float:
        return self.total_mass - 2 * self.wheel_mass - 2 * self.caster_mass

    @property
    def wheel_spin_inertia(self) -> float:
        return 0.4 * self.wheel_mass * self.wheel_radius ** 2  # solid sphere

    @property
    def yaw_inertia_total(self) -> float:
        """Total yaw inertia about the axle midpoint (the decoupling value M L^2 / 4)."""
        return self.total_mass * self.wheel_separation ** 2 / 4

    @property
    def base_inertia(self) -> tuple[float, float, float]:
        """(ixx, iyy, izz) of the base link so that the whole robot's yaw inertia is M L^2/4."""
        wy = self.wheel_separation / 2
        izz_other = (2 * (self.wheel_mass * wy ** 2 + self.wheel_spin_inertia)
                     + 2 * (self.caster_mass * self.caster_x ** 2 + 0.4 * self.caster_mass * self.caster_radius ** 2))
        izz = self.yaw_inertia_total - izz_other
        if izz <= 0:
            raise ValueError("RobotParams: wheels and casters alone exceed the yaw inertia M L^2/4")
        ixx = iyy = 0.6 * izz  # a flat-ish body: pitch/roll inertia below yaw
        return ixx, iyy, izz

    @property
    def effective_rim_mass(self) -> float:
        """Mass each wheel rim accelerates (equal for straight driving and turning in place)."""
        return self.total_mass / 4 + self.yaw_inertia_total / self.wheel_separation ** 2 + \
            self.wheel_spin_inertia / self.wheel_radius ** 2

    @property
    def rim_accel(self) -> float:
        """Rim acceleration (m/s^2) the torque limit gives, ignoring friction losses."""
        return self.wheel_torque / self.wheel_radius / self.effective_rim_mass

    def to_dict(self) -> dict:
        return asdict(self)


def urdf(params: RobotParams = RobotParams()) -> str:
    """The URDF text of the robot."""
    p = params
    ixx, iyy, izz = p.base_inertia
    r = p.wheel_radius
    body_h = p.body_top - p.body_bottom
    body_z = (p.body_top + p.body_bottom) / 2 - r  # base frame is at axle height
    ws = p.wheel_spin_inertia
    ci = 0.4 * p.caster_mass * p.caster_radius ** 2
    caster_z = p.caster_radius - r
    if p.lidar_section_radius is None:
        body_collision = f"""    <collision><origin xyz="0 0 {body_z}"/>
      <geometry><cylinder radius="{p.body_radius}" length="{body_h}"/></geometry></collision>"""
    else:  # a body cylinder below the scan plane and a turret of the section radius through it
        split = p.lidar_height - p.section_half_height
        if not p.body_bottom < split < p.lidar_height < p.body_top:
            raise ValueError("RobotParams: the turret must start between the body bottom and the LiDAR plane")
        low_h, top_h = split - p.body_bottom, p.body_top - split
        body_collision = f"""    <collision><origin xyz="0 0 {(split + p.body_bottom) / 2 - r}"/>
      <geometry><cylinder radius="{p.body_radius}" length="{low_h}"/></geometry></collision>
    <collision><origin xyz="0 0 {(p.body_top + split) / 2 - r}"/>
      <geometry><cylinder radius="{p.lidar_section_radius}" length="{top_h}"/></geometry></collision>"""

    def wheel(name: str, y: float) -> str:
        return f"""
  <link name="{name}">
    <inertial><origin xyz="0 0 0"/><mass value="{p.wheel_mass}"/>
      <inertia ixx="{ws}" iyy="{ws}" izz="{ws}" ixy="0" ixz="0" iyz="0"/></inertial>
    <collision><origin xyz="0 0 0"/><geometry><sphere radius="{r}"/></geometry></collision>
    <visual><origin xyz="0 0 0"/><geometry><sphere radius="{r}"/></geometry></visual>
  </link>
  <joint name="{name}_joint" type="continuous">
    <parent link="base_link"/><child link="{name}"/>
    <origin xyz="0 {y} 0"/><axis xyz="0 1 0"/><dynamics damping="0" friction="0"/>
  </joint>"""

    def caster(name: str, x: float) -> str:
        return f"""
  <link name="{name}">
    <inertial><origin xyz="0 0 0"/><mass value="{p.caster_mass}"/>
      <inertia ixx="{ci}" iyy="{ci}" izz="{ci}" ixy="0" ixz="0" iyz="0"/></inertial>
    <collision><origin xyz="0 0 0"/><geometry><sphere radius="{p.caster_radius}"/></geometry></collision>
  </link>
  <joint name="{name}_joint" type="fixed">
    <parent link="base_link"/><child link="{name}"/><origin xyz="{x} 0 {caster_z}"/>
  </joint>"""

    return f"""<?xml version="1.0"?>
<robot name="lstp_disk_robot">
  <link name="base_link">
    <inertial><origin xyz="0 0 0"/><mass value="{p.base_mass}"/>
      <inertia ixx="{ixx}" iyy="{iyy}" izz="{izz}" ixy="0" ixz="0" iyz="0"/></inertial>
{body_collision}
    <visual><origin xyz="0 0 {body_z}"/>
      <geometry><cylinder radius="{p.body_radius}" length="{body_h}"/></geometry></visual>
  </link>{wheel("wheel_left", p.wheel_separation / 2)}{wheel("wheel_right", -p.wheel_separation / 2)}\
{caster("caster_front", p.caster_x)}{caster("caster_back", -p.caster_x)}
</robot>
"""


LEFT_WHEEL, RIGHT_WHEEL, FRONT_CASTER, BACK_CASTER = 0, 1, 2, 3
"""Joint / link indices of the generated URDF (in the order of the file)."""


def urdf_path(params: RobotParams = RobotParams()) -> str:
    """Write the URDF once per parameter set (content-addressed file under the temp dir)."""
    text = urdf(params)
    h = hashlib.sha256(text.encode()).hexdigest()[:12]
    d = Path(tempfile.gettempdir()) / "lstp_pybullet_urdf"
    d.mkdir(parents=True, exist_ok=True)
    path = d / f"robot_{h}.urdf"
    if not path.is_file():
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(text)
        os.replace(tmp, path)
    return str(path)
