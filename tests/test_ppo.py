"""GAE against a numpy reference; PPO loss terms against hand-computed values."""
import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lstp_jax.ppo import PPOConfig, Transition, gae, gaussian_entropy, gaussian_logp, ppo_loss


def gae_reference(r, v, d, last, gamma, lam):
    T, N = r.shape
    adv = np.zeros((T, N))
    nxt_adv = np.zeros(N)
    nxt_v = last.copy()
    for t in reversed(range(T)):
        nd = 1.0 - d[t]
        delta = r[t] + gamma * nxt_v * nd - v[t]
        nxt_adv = delta + gamma * lam * nd * nxt_adv
        adv[t] = nxt_adv
        nxt_v = v[t]
    return adv, adv + v


def test_gae_matches_numpy():
    rng = np.random.default_rng(0)
    T, N = 37, 5
    r, v = rng.normal(size=(T, N)), rng.normal(size=(T, N))
    d = rng.random((T, N)) < 0.1
    last = rng.normal(size=N)
    adv, ret = gae(jnp.asarray(r), jnp.asarray(v), jnp.asarray(d), jnp.asarray(last), 0.99, 0.95)
    ra, rr = gae_reference(r, v, d.astype(float), last, 0.99, 0.95)
    np.testing.assert_allclose(adv, ra, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(ret, rr, rtol=1e-5, atol=1e-5)


def test_gae_one_step_cases():
    # terminal step: advantage = r - v; non-terminal: r + gamma * v_next - v
    adv, _ = gae(jnp.array([[1.0, 1.0]]), jnp.array([[0.5, 0.5]]), jnp.array([[True, False]]),
                 jnp.array([2.0, 2.0]), 0.9, 0.95)
    np.testing.assert_allclose(adv[0], [0.5, 1.0 + 0.9 * 2.0 - 0.5], atol=1e-6)


def test_gaussian_logp_and_entropy():
    x, m, ls = jnp.array([[0.3, -1.0]]), jnp.array([[0.0, 0.5]]), jnp.array([0.2, -0.4])
    s = np.exp([0.2, -0.4])
    ref = sum(-0.5 * ((xi - mi) / si) ** 2 - math.log(si) - 0.5 * math.log(2 * math.pi)
              for xi, mi, si in zip([0.3, -1.0], [0.0, 0.5], s))
    assert float(gaussian_logp(x, m, ls)[0]) == pytest.approx(ref, rel=1e-6)
    assert float(gaussian_entropy(ls)) == pytest.approx(sum(0.5 * math.log(2 * math.pi * math.e * si ** 2) for si in s), rel=1e-6)


def test_ppo_loss_hand_computed():
    """A 'network' with fixed outputs lets every term be computed by hand."""
    mean_out = jnp.array([[0.0, 0.0], [0.0, 0.0]])
    log_std = jnp.zeros(2)
    value_out = jnp.array([1.0, 0.0])
    apply_fn = lambda params, scans, state: (mean_out + params["shift"], log_std, value_out)
    params = {"shift": jnp.zeros(2)}
    actions = jnp.array([[0.1, 0.0], [0.0, -0.2]])
    new_logp = np.asarray(gaussian_logp(actions, mean_out, log_std))
    old_logp = jnp.asarray(new_logp - np.array([0.3, -0.1]))  # ratios e^0.3 = 1.35, e^-0.1 = 0.905
    batch = Transition(scans=jnp.zeros((2, 1, 1)), state=jnp.zeros((2, 4)), action=actions, logp=old_logp,
                       value=jnp.array([0.5, 0.1]), reward=jnp.zeros(2), done=jnp.zeros(2, bool))
    adv = jnp.array([1.0, -1.0])
    ret = jnp.array([2.0, 0.5])
    cfg = PPOConfig(norm_adv=False)
    loss, aux = ppo_loss(params, apply_fn, batch, adv, ret, cfg)
    r = np.exp([0.3, -0.1])
    pg = -np.mean([min(r[0] * 1.0, 1.2 * 1.0), min(r[1] * -1.0, 0.8 * -1.0)])
    # value 1.0 vs old 0.5 clipped to 0.7; value 0.0 vs old 0.1: unclipped (within 0.2)
    vf = 0.5 * np.mean([max((1.0 - 2.0) ** 2, (0.7 - 2.0) ** 2), max((0.0 - 0.5) ** 2, (0.0 - 0.5) ** 2)])
    ent = 2 * 0.5 * math.log(2 * math.pi * math.e)
    assert float(aux["loss/policy"]) == pytest.approx(pg, rel=1e-5)
    assert float(aux["loss/value"]) == pytest.approx(vf, rel=1e-5)
    assert float(aux["entropy"]) == pytest.approx(ent, rel=1e-5)
    assert float(loss) == pytest.approx(pg + 1.0 * vf - 0.01 * ent, rel=1e-5)
    assert float(aux["clip_frac"]) == pytest.approx(0.5)  # only the first ratio leaves [0.8, 1.2]
    assert float(aux["approx_kl"]) == pytest.approx(np.mean((r - 1) - np.log(r)), rel=1e-4)


def test_advantage_normalisation():
    apply_fn = lambda p, s, st: (jnp.zeros((4, 2)), jnp.zeros(2), jnp.zeros(4))
    batch = Transition(scans=jnp.zeros((4, 1, 1)), state=jnp.zeros((4, 4)), action=jnp.zeros((4, 2)),
                       logp=gaussian_logp(jnp.zeros((4, 2)), jnp.zeros((4, 2)), jnp.zeros(2)),
                       value=jnp.zeros(4), reward=jnp.zeros(4), done=jnp.zeros(4, bool))
    _, aux = ppo_loss({}, apply_fn, batch, jnp.array([1.0, 2.0, 3.0, 4.0]), jnp.zeros(4), PPOConfig())
    assert abs(float(aux["loss/policy"])) < 1e-6  # ratio 1, normalised advantages mean 0


def test_ppo_loss_on_live_samples_equals_the_loss_on_their_subset():
    """``Transition.live`` (robots that stood still, ``--static-robots``): the loss, its metrics
    and its gradient are those of the batch with the dead samples removed (advantages normalised
    over the live ones), on random inputs; all-live equals no mask."""
    k = jax.random.split(jax.random.PRNGKey(3), 8)
    n = 12
    x = jax.random.normal(k[0], (n, 4))

    def apply_fn(params, scans, state):
        return state @ params["w"], params["log_std"], state @ params["v"]

    params = {"w": 0.3 * jax.random.normal(k[1], (4, 2)), "log_std": jnp.array([-0.5, -1.0]),
              "v": jax.random.normal(k[2], (4,))}
    action = jax.random.normal(k[3], (n, 2))
    logp = gaussian_logp(action, x @ params["w"], params["log_std"]) + 0.3 * jax.random.normal(k[4], (n,))
    live = np.zeros(n, np.float32)
    live[[0, 2, 3, 5, 8, 9, 11]] = 1.0
    batch = Transition(scans=jnp.zeros((n, 1, 1)), state=x, action=action, logp=logp,
                       value=jax.random.normal(k[5], (n,)), reward=jnp.zeros(n), done=jnp.zeros(n, bool),
                       live=jnp.asarray(live))
    adv, ret = jax.random.normal(k[6], (n,)), jax.random.normal(k[7], (n,))
    keep = np.flatnonzero(live)
    sub = jax.tree.map(lambda a: a[keep], batch._replace(live=None))
    cfg = PPOConfig(norm_adv=True)
    f = lambda b, a, r: jax.value_and_grad(lambda p: ppo_loss(p, apply_fn, b, a, r, cfg), has_aux=True)(params)
    (l_m, aux_m), g_m = f(batch, adv, ret)
    (l_s, aux_s), g_s = f(sub, adv[keep], ret[keep])
    assert float(l_m) == pytest.approx(float(l_s), rel=1e-5, abs=1e-6)
    for key in aux_s:
        assert float(aux_m[key]) == pytest.approx(float(aux_s[key]), rel=1e-5, abs=1e-6), key
    for a, b in zip(jax.tree.leaves(g_m), jax.tree.leaves(g_s)):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)
    (l_all, _), _ = f(batch._replace(live=jnp.ones(n)), adv, ret)
    (l_none, _), _ = f(batch._replace(live=None), adv, ret)
    assert float(l_all) == pytest.approx(float(l_none), rel=1e-5)
    assert abs(float(l_m) - float(l_none)) > 1e-3  # the mask changes it


def test_ppo_config_validation():
    with pytest.raises(ValueError, match="ppo.lr"):
        PPOConfig(lr=-1.0).validate()
    with pytest.raises(ValueError, match="ppo.gamma"):
        PPOConfig(gamma=1.5).validate()


def test_kl_adaptive_rule_and_its_scaled_target():
    """SPEC §8's rule: lr x 0.9 above 1.5 target, x 1.1 below 0.5 target, clipped to [lr_min, lr_max];
    a scale multiplies both thresholds (the trainer's final anneal)."""
    from lstp_jax.ppo import kl_adapt, make_optimizer
    cfg = PPOConfig(lr=1e-4, target_kl=0.01, lr_min=1e-5, lr_max=1e-3)
    state = make_optimizer(cfg).init({"w": jnp.zeros(3)})
    lr = lambda s: float(s[1].hyperparams["learning_rate"])  # noqa: E731
    for kl, scale, want in [(0.02, 1.0, 0.9e-4), (0.003, 1.0, 1.1e-4), (0.01, 1.0, 1e-4),
                            (0.003, 0.1, 0.9e-4), (0.0004, 0.1, 1.1e-4), (0.001, 0.1, 1e-4)]:
        got = lr(kl_adapt(state, jnp.float32(kl), cfg, jnp.float32(scale)))
        assert got == pytest.approx(want, rel=1e-6), (kl, scale)
    # the floor and the ceiling
    low = make_optimizer(dataclasses.replace(cfg, lr=1e-5)).init({"w": jnp.zeros(3)})
    assert lr(kl_adapt(low, jnp.float32(1.0), cfg)) == pytest.approx(1e-5, rel=1e-6)
    high = make_optimizer(dataclasses.replace(cfg, lr=1e-3)).init({"w": jnp.zeros(3)})
    assert lr(kl_adapt(high, jnp.float32(0.0), cfg)) == pytest.approx(1e-3, rel=1e-6)
    # scale 1 is the unscaled rule to the bit, on random KLs around the thresholds
    kls = jax.random.uniform(jax.random.PRNGKey(0), (200,), minval=0.0, maxval=0.03)
    for kl in np.asarray(kls):
        a = kl_adapt(state, jnp.float32(kl), cfg)
        b = kl_adapt(state, jnp.float32(kl), cfg, jnp.float32(1.0))
        assert lr(a) == lr(b)
