"""The simulator's counter-based noise (lstp_jax.rng): range, distribution, independence."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from lstp_jax import rng


def test_unit_draw_is_inside_the_open_interval_for_every_top_pattern():
    # the top 24 bits decide the value: check every extreme pattern and a random sample of all others
    edge = np.array([0, 1, 0xFF, 0x100, 0xFFFFFEFF, 0xFFFFFF00, 0xFFFFFFFE, 0xFFFFFFFF], np.uint32)
    sample = np.random.default_rng(0).integers(0, 2 ** 32, 100_000, dtype=np.uint64).astype(np.uint32)
    u = np.asarray(rng.unit_from_bits(jnp.asarray(np.concatenate([edge, sample]))))
    assert u.dtype == np.float32
    assert (u > 0).all() and (u < 1).all()
    # the cap touches the top cell only: a value one cell below keeps its centre
    below = np.asarray(rng.unit_from_bits(jnp.asarray(np.array([0xFFFFFE00], np.uint32))))[0]
    assert below == np.float32((2 ** 24 - 2) * 2.0 ** -24 + 2.0 ** -25)


def test_normal_is_finite_at_the_extreme_bits():
    # erfinv(2u - 1) of the extreme unit draws: finite and about +-5.4 sigma
    u = rng.unit_from_bits(jnp.asarray(np.array([0, 0xFFFFFFFF], np.uint32)))
    z = np.asarray(rng.normal_from_unit(u))
    assert np.isfinite(z).all()
    assert 5.0 < -z[0] < 6.0 and 5.0 < z[1] < 6.0


def test_uniform_and_normal_distributions():
    key = jax.random.PRNGKey(3)
    u = np.asarray(rng.uniform(key, 1, (200_000,)))
    assert stats.kstest(u, "uniform").pvalue > 1e-3
    z = np.asarray(rng.normal(key, 2, (200_000,)))
    assert np.isfinite(z).all()
    assert stats.kstest(z, "norm").pvalue > 1e-3
    s = np.asarray(rng.uniform(key, 3, (50_000,), minval=-np.pi, maxval=np.pi))
    assert s.min() >= -np.pi and s.max() <= np.pi
    assert abs(s.mean()) < 0.03


@pytest.mark.parametrize("pair", [((0, 1), (0, 2)), ((0, 1), (1, 1))])
def test_streams_and_keys_are_uncorrelated(pair):
    (k1, s1), (k2, s2) = pair
    a = np.asarray(rng.normal(jax.random.PRNGKey(k1), s1, (100_000,)))
    b = np.asarray(rng.normal(jax.random.PRNGKey(k2), s2, (100_000,)))
    assert abs(np.corrcoef(a, b)[0, 1]) < 0.02


def test_deterministic_for_a_key_and_split_gives_distinct_keys():
    key = jax.random.PRNGKey(11)
    np.testing.assert_array_equal(np.asarray(rng.normal(key, 1, (64,))), np.asarray(rng.normal(key, 1, (64,))))
    ks = np.asarray(rng.split(key, 4))
    assert ks.shape == (4, 2) and len({tuple(k) for k in ks}) == 4
