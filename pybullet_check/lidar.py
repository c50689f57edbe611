"""LiDAR in PyBullet: the surrogate's beam geometry, range and noise, one ``rayTestBatch`` per step.

* Beams: ``lstp_jax.sensor.beam_angles`` (beam i at heading - FOV/2 + i FOV/(B-1)), in the
  horizontal plane at ``RobotParams.lidar_height``, range measured from the robot centre,
  readings clipped to [0, max_range].
* Own body: a Bullet ray that starts inside a shape does not report it, and relying on that is
  fragile, so every ray starts on a circle of radius ``body_radius + start_margin`` (0.182 m)
  around the robot centre -- just outside its own cylinder -- and the reading is
  ``start + fraction * (max_range - start)``. Everything within 0.182 m of the centre is
  therefore unseen; in the surrogate only an obstacle or robot already overlapping the disk
  (a collision, which ends the trial) can be there.
* All robots' rays go in ONE ``rayTestBatch`` call (chunked below ``MAX_RAYS`` = 16383:
  Bullet silently returns nothing at exactly 16384 rays).
* The LiDAR plane cuts the other robots' cylinders at their full radius, so robots see each
  other as disks of 0.18 m, as in the surrogate.
* Noise as ``lstp_jax.sensor.scan``: additive Gaussian (``noise_std``) clipped to
  +-``noise_clip``, then dropout to max range, then clipping to [0, max_range]; drawn from a
  numpy ``Generator`` (same distribution as the surrogate, not the same samples).
"""
from __future__ import annotations

import numpy as np
import pybullet as pb

from lstp_jax.config import LidarConfig

from .robot import RobotParams

MAX_RAYS = 16383


def beam_angles(lidar: LidarConfig) -> np.ndarray:
    """The surrogate's beam angles (``lstp_jax.sensor.beam_angles``) as float64 numpy."""
    return -lidar.fov / 2 + np.arange(lidar.beam_count, dtype=np.float64) * (lidar.fov / (lidar.beam_count - 1))


class BulletLidar:
    """Ray geometry for one world; ``scan(cid, pos, yaw)`` -> (A, B) noise-free ranges."""

    def __init__(self, lidar: LidarConfig, params: RobotParams = RobotParams(), start_margin: float = 0.002,
                 mask: int = -1):
        self.lidar = lidar
        self.mask = mask
        self.params = params
        self.angles = beam_angles(lidar)
        self.start = params.body_radius + start_margin
        if self.start >= lidar.max_range:
            raise ValueError("LiDAR max range is inside the robot body")

    def rays(self, pos: np.ndarray, yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(ray_from (A*B, 3), ray_to (A*B, 3)) for robots at pos (A, 2), yaw (A,)."""
        ang = yaw[:, None] + self.angles[None, :]
        d = np.stack([np.cos(ang), np.sin(ang)], -1)  # (A, B, 2)
        z = np.full(ang.shape + (1,), self.params.lidar_height)
        p0 = np.concatenate([pos[:, None, :] + self.start * d, z], -1)
        p1 = np.concatenate([pos[:, None, :] + self.lidar.max_range * d, z], -1)
        return p0.reshape(-1, 3), p1.reshape(-1, 3)

    def scan(self, cid: int, pos: np.ndarray, yaw: np.ndarray) -> np.ndarray:
        """Noise-free ranges (A, B) from the robot centres, in [0, max_range]."""
        a, b = len(pos), len(self.angles)
        p0, p1 = self.rays(np.asarray(pos, np.float64), np.asarray(yaw, np.float64))
        frac = np.ones(a * b)
        hit = np.zeros(a * b, bool)
        for s in range(0, a * b, MAX_RAYS):
            res = pb.rayTestBatch(p0[s:s + MAX_RAYS], p1[s:s + MAX_RAYS], numThreads=1,
                                  collisionFilterMask=self.mask, physicsClientId=cid)
            if len(res) != len(p0[s:s + MAX_RAYS]):
                raise RuntimeError(f"rayTestBatch returned {len(res)} results for {len(p0[s:s + MAX_RAYS])} rays")
            hit[s:s + len(res)] = [r[0] >= 0 for r in res]
            frac[s:s + len(res)] = [r[2] for r in res]
        z = np.where(hit, self.start + frac * (self.lidar.max_range - self.start), self.lidar.max_range)
        return np.clip(z.reshape(a, b), 0.0, self.lidar.max_range)

    def noisy(self, z: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The surrogate's noise model on clean ranges ``z``."""
        lid = self.lidar
        if lid.noise_std > 0:
            z = z + np.clip(lid.noise_std * rng.standard_normal(z.shape), -lid.noise_clip, lid.noise_clip)
        if lid.dropout > 0:
            z = np.where(rng.uniform(size=z.shape) < lid.dropout, lid.max_range, z)
        return np.clip(z, 0.0, lid.max_range)
