"""HS weights, the obstacle rewards and the goal reward on hand-built cases."""
import math

import jax.numpy as jnp
import numpy as np
import pytest

from lstp_jax import reward as R
from lstp_jax.config import preset
from lstp_jax.sensor import beam_angles


@pytest.fixture(scope="module")
def cfg():
    return preset("single-30")


@pytest.mark.parametrize("w", [0.0, 1.0, -2.0, math.pi])
def test_hs_weights_sum_and_peak(cfg, w):
    wts = np.asarray(R.hs_weights(jnp.array([w]), cfg.lidar, cfg.reward))[0]
    assert wts.sum() == pytest.approx(0.5, abs=1e-6)
    ang = np.asarray(beam_angles(cfg.lidar))
    assert np.argmax(wts) == np.argmin(np.abs(ang - w * 0.125))
    # Gaussian shape: ratio between two beams equals the closed form
    sig = 0.1 * math.pi
    i, j = 10, 70
    assert wts[i] / wts[j] == pytest.approx(math.exp(-((ang[i] - w / 8) ** 2 - (ang[j] - w / 8) ** 2) / (2 * sig ** 2)), rel=1e-4)


def test_free_space_costs_nothing(cfg):
    z = jnp.full((1, 130), 4.0)
    assert float(R.obstacle_reward(z, jnp.zeros(1), cfg.lidar, cfg.reward)[0]) == 0.0


def test_uniform_wall_hand_computed(cfg):
    # every beam reads 2 m: HS = -0.05 * 0.5 * (4 - 2) = -0.05; min z = 2 >= 1: no proximity
    z = jnp.full((1, 130), 2.0)
    assert float(R.obstacle_reward(z, jnp.array([0.7]), cfg.lidar, cfg.reward)[0]) == pytest.approx(-0.05, abs=1e-6)
    # every beam reads 0.5 m: HS = -0.05*0.5*3.5 = -0.0875, proximity = -0.03*(1-0.5) = -0.015
    z = jnp.full((1, 130), 0.5)
    assert float(R.obstacle_reward(z, jnp.array([0.0]), cfg.lidar, cfg.reward)[0]) == pytest.approx(-0.1025, abs=1e-6)
    conv = cfg.override(reward={"obstacle_reward": "conventional"})
    assert float(R.obstacle_reward(z, jnp.array([0.0]), conv.lidar, conv.reward)[0]) == pytest.approx(-0.015, abs=1e-7)


def test_single_blocked_beam(cfg):
    # one beam (the predicted-heading beam for w=0 is beam 64/65) reads 1 m, the rest free
    z = np.full((1, 130), 4.0, np.float32)
    z[0, 64] = 1.0
    wts = np.asarray(R.hs_weights(jnp.zeros(1), cfg.lidar, cfg.reward))[0]
    expect = -0.05 * wts[64] * 3.0
    assert float(R.obstacle_reward(jnp.asarray(z), jnp.zeros(1), cfg.lidar, cfg.reward)[0]) == pytest.approx(expect, rel=1e-5)


def test_goal_arrival_collision(cfg):
    z = jnp.full((3, 130), 4.0)
    prev = jnp.array([2.0, 2.0, 0.15])
    now = jnp.array([1.9, 2.05, 0.05])
    arrived = jnp.array([False, False, True])
    collided = jnp.array([False, True, False])
    r = np.asarray(R.reward(prev, now, z, jnp.zeros(3), arrived, collided, cfg.lidar, cfg.reward))
    np.testing.assert_allclose(r, [3.5 * 0.1, 3.5 * -0.05 - 2.0, 2.0], atol=1e-6)
