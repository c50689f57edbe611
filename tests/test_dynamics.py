"""Closed-form motion with noise off; slip spread with noise on."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lstp_jax import dynamics
from lstp_jax.config import preset


@pytest.fixture(scope="module")
def cfg():
    return preset("single-5").without_noise()


def rollout(cfg, cmd, n, wheels0=None, key=0):
    """Drive one robot from the origin with constant command for n steps; numpy loop of jitted step."""
    rb, dyn = cfg.robot, cfg.dynamics

    @jax.jit
    def step(carry, k):
        pos, yaw, wheels = carry
        wheels, vel, lat = dynamics.drive(k, wheels, cmd[None], rb, dyn)
        pos, yaw = dynamics.arc_pose(pos, yaw, vel, lat, rb.dt)
        return (pos, yaw, wheels), (pos[0], yaw[0])

    w0 = jnp.zeros((1, 2)) if wheels0 is None else wheels0
    carry = (jnp.zeros((1, 2)), jnp.zeros((1,)), w0)
    carry, (ps, ys) = jax.lax.scan(step, carry, jax.random.split(jax.random.PRNGKey(key), n))
    return np.asarray(ps), np.asarray(ys)


def test_straight_line_matches_closed_form(cfg):
    n = 120
    ps, ys = rollout(cfg, jnp.array([1.0, 0.0]), n)
    a = cfg.dynamics.wheel_accel_max * cfg.robot.dt
    v = np.minimum(1.0, a * np.arange(1, n + 1))  # rate-limited ramp
    x = np.cumsum(v) * cfg.robot.dt
    np.testing.assert_allclose(ps[:, 0], x, atol=1e-5)
    np.testing.assert_allclose(ps[:, 1], 0.0, atol=1e-6)
    np.testing.assert_allclose(ys, 0.0, atol=1e-6)


def test_rotation_in_place_matches_closed_form(cfg):
    n = 90
    w = math.pi / 2
    ps, ys = rollout(cfg, jnp.array([0.0, w]), n)
    a = cfg.dynamics.wheel_accel_max * cfg.robot.dt
    rim = np.minimum(w * cfg.dynamics.wheel_separation / 2, a * np.arange(1, n + 1))
    yaw = np.cumsum(rim * 2 / cfg.dynamics.wheel_separation) * cfg.robot.dt
    yaw = np.arctan2(np.sin(yaw), np.cos(yaw))
    np.testing.assert_allclose(ps, 0.0, atol=1e-6)
    np.testing.assert_allclose(np.unwrap(ys), np.unwrap(yaw), atol=1e-5)


def test_arc_matches_circle(cfg):
    """Starting at the target wheel speeds, (v, w) constant traces the exact circle."""
    v, w, n = 0.8, 1.3, 200
    wheels0 = dynamics.wheel_targets(jnp.array([[v, w]]), cfg.dynamics.wheel_separation)
    ps, ys = rollout(cfg, jnp.array([v, w]), n, wheels0=wheels0)
    t = np.arange(1, n + 1) * cfg.robot.dt
    np.testing.assert_allclose(ps[:, 0], v / w * np.sin(w * t), atol=1e-4)
    np.testing.assert_allclose(ps[:, 1], v / w * (1 - np.cos(w * t)), atol=1e-4)


def test_command_mapping_round_trip():
    a = jax.random.normal(jax.random.PRNGKey(0), (100, 2))
    cmd = dynamics.command_from_action(a, 1.0, math.pi)
    assert float(cmd[:, 0].min()) >= 0 and float(cmd[:, 0].max()) <= 1
    assert float(jnp.abs(cmd[:, 1]).max()) <= math.pi
    np.testing.assert_allclose(dynamics.action_from_command(cmd, 1.0, math.pi), a, atol=2e-3)


def spread(cfg, n_runs=64, n=300):
    rb, dyn = cfg.robot, cfg.dynamics
    cmd = jnp.array([[1.0, 0.5]])

    def one(key):
        def step(carry, k):
            pos, yaw, wheels = carry
            wheels, vel, lat = dynamics.drive(k, wheels, cmd, rb, dyn)
            pos, yaw = dynamics.arc_pose(pos, yaw, vel, lat, rb.dt)
            return (pos, yaw, wheels), None
        carry = (jnp.zeros((1, 2)), jnp.zeros((1,)), jnp.zeros((1, 2)))
        (pos, _, _), _ = jax.lax.scan(step, carry, jax.random.split(key, n))
        return pos[0]

    finals = jax.jit(jax.vmap(one))(jax.random.split(jax.random.PRNGKey(1), n_runs))
    return float(np.std(np.asarray(finals), axis=0).mean())


def test_slip_spread_scales_with_noise():
    base = preset("single-5").without_noise()
    s0 = spread(base, n_runs=4)
    lo = base.override(dynamics={"slip_std": 0.01, "lateral_slip_std": 0.0025, "slip_clip": 0.5})
    hi = base.override(dynamics={"slip_std": 0.04, "lateral_slip_std": 0.01, "slip_clip": 0.5})
    s_lo, s_hi = spread(lo), spread(hi)
    assert s0 < 1e-6
    assert s_lo > 1e-4
    assert 2.5 < s_hi / s_lo < 6.0  # ~linear in the noise scale (4x)
