"""The planner expert as a teacher through PPO: the BC term of ``ppo.make_train`` and
``teacher.TeacherBuffer``'s collection (``lstp_jax.train --teacher-coef``)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lstp_jax.config import preset
from lstp_jax.env import NavEnv
from lstp_jax.networks import make_network
from lstp_jax.ppo import PPOConfig, Teacher, make_train, teacher_loss
from lstp_jax.teacher import TeacherBuffer

CFG = preset("single-5").override(robot={"dt": 1 / 15}, episode={"max_steps": 100})
PPO = PPOConfig(rollout_len=8, minibatches=2, epochs=2)


@pytest.fixture(scope="module")
def trainers():
    env = NavEnv(CFG)
    net = make_network("lstp", hidden=16)
    with_t = make_train(env, net, PPO, num_envs=2, teacher_coef=1.0, teacher_batch=32)
    without = make_train(env, net, PPO, num_envs=2)
    return net, with_t, without


def _teacher(weight: float, m: int = 64, seed: int = 0) -> Teacher:
    rng = np.random.default_rng(seed)
    f, b = CFG.lidar.frames, CFG.lidar.beam_count
    return Teacher(scans=jnp.asarray(rng.uniform(0.3, 4.0, (m, f, b)), jnp.float32),
                   state=jnp.asarray(np.c_[rng.uniform(0.5, 4, m), rng.uniform(-3, 3, m), rng.uniform(0, 1, m),
                                           rng.uniform(-1, 1, m)], jnp.float32),
                   label=jnp.asarray(np.tile([[1.2, -0.8]], (m, 1)), jnp.float32),
                   weight=jnp.full((m,), weight, jnp.float32))


def test_a_teacher_without_weight_is_ppo_alone(trainers):
    """A buffer of padding only (weight 0) changes nothing: the same parameters, bit for bit, as
    the trainer without a teacher (the BC term draws from keys of its own)."""
    _, with_t, without = trainers
    key = jax.random.PRNGKey(3)
    r_a, m_a = with_t.update_chunk(with_t.init(key), 2, _teacher(0.0))
    r_b, m_b = without.update_chunk(without.init(key), 2)
    for a, b in zip(jax.tree.leaves(r_a.params), jax.tree.leaves(r_b.params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert "loss/teacher" in m_a and "loss/teacher" not in m_b
    np.testing.assert_array_equal(np.asarray(m_a["loss/teacher"]), 0.0)


def test_the_teacher_term_pulls_the_policy_to_its_labels(trainers):
    net, with_t, without = trainers
    key = jax.random.PRNGKey(4)
    t = _teacher(1.0)
    r0 = with_t.init(key)
    before = float(teacher_loss(r0.params, net.apply, t, jnp.arange(64)))
    r1, r2 = with_t.init(key), without.init(key)
    for _ in range(3):  # 6 updates, through the programs the test above compiled
        r1, m = with_t.update_chunk(r1, 2, t)
        r2, _ = without.update_chunk(r2, 2)
    after = float(teacher_loss(r1.params, net.apply, t, jnp.arange(64)))
    ppo_only = float(teacher_loss(r2.params, net.apply, t, jnp.arange(64)))
    assert after < 0.8 * before and after < 0.8 * ppo_only, (before, after, ppo_only)
    assert np.all(np.isfinite(np.asarray(m["loss/teacher"])))
    # the weighted mean: a half-filled buffer is the mean over its filled half
    half = t._replace(weight=t.weight.at[32:].set(0.0), label=t.label.at[32:].set(100.0))
    np.testing.assert_allclose(float(teacher_loss(r0.params, net.apply, half, jnp.arange(64))),
                               float(teacher_loss(r0.params, net.apply, t, jnp.arange(32))), rtol=1e-6)
    # the speed channel alone: the turn channel's error does not count
    only_v = float(teacher_loss(r0.params, net.apply, t, jnp.arange(64), (1.0, 0.0)))
    only_w = float(teacher_loss(r0.params, net.apply, t, jnp.arange(64), (0.0, 1.0)))
    np.testing.assert_allclose(only_v + only_w, before, rtol=1e-5)
    assert only_v > 0 and only_w > 0
    with pytest.raises(ValueError, match="teacher_coef"):
        make_train(NavEnv(CFG), net, PPO, num_envs=2, teacher_coef=-1.0)


def test_teacher_buffer_keeps_the_newest_labelled_states():
    """Each refresh adds the active steps of the policy's rollouts, labelled by the expert in the
    policy's action space; a full ring keeps the newest ``size``."""
    from lstp_jax.dynamics import action_from_command
    net = make_network("lstp", hidden=16)
    params = net.init(jax.random.PRNGKey(0), jnp.zeros((1, 5, 130)), jnp.zeros((1, 4)))
    buf = TeacherBuffer(CFG, net, size=300, episodes=2, rollout_steps=60)
    got = buf.refresh(params, jax.random.PRNGKey(1))
    assert 0 < got["samples"] <= 120 and buf.filled == got["samples"]
    t = buf.arrays()
    n = buf.filled
    np.testing.assert_array_equal(np.asarray(t.weight[:n]), 1.0)
    np.testing.assert_array_equal(np.asarray(t.weight[n:]), 0.0)
    lab = np.asarray(t.label[:n])
    bound = float(np.asarray(action_from_command(jnp.array([[CFG.robot.v_max, CFG.robot.w_max]]), CFG.robot.v_max,
                                                 CFG.robot.w_max, eps=0.02)).max())
    assert np.isfinite(lab).all() and np.abs(lab).max() <= bound + 1e-5
    assert np.asarray(t.scans[:n]).min() >= 0 and np.asarray(t.scans[:n]).max() <= CFG.lidar.max_range
    for i in range(2, 8):
        before = buf.filled
        got = buf.refresh(params, jax.random.PRNGKey(i))
        assert buf.filled == min(300, before + got["samples"])
    assert buf.filled == 300
    last = got["samples"]
    newest = np.asarray(buf.arrays().label)[(buf._next - last + np.arange(last)) % 300]
    assert newest.shape == (last, 2) and np.isfinite(newest).all()
    with pytest.raises(ValueError, match="one robot"):
        TeacherBuffer(preset("multi-10"), net, size=300, episodes=1, rollout_steps=10)


def test_teacher_flags_are_validated():
    from lstp_jax.train import METRIC_KEYS, TEACHER_CHANNELS, TEACHER_KEYS, TrainConfig, metric_keys
    # the teacher's metrics columns only in a run that has a teacher (every column stays a number)
    assert metric_keys(TrainConfig()) == METRIC_KEYS and not set(TEACHER_KEYS) & set(METRIC_KEYS)
    assert metric_keys(TrainConfig(teacher_coef=0.1)) == METRIC_KEYS + TEACHER_KEYS
    assert TrainConfig().teacher_coef == 0.0  # off by default: PPO alone, as the paper trains
    assert TEACHER_CHANNELS["speed"] == (1.0, 0.0) and TEACHER_CHANNELS["both"] == (1.0, 1.0)
    for bad, match in ((dict(teacher_coef=-0.1), "--teacher-coef"), (dict(teacher_coef=float("nan")), "--teacher-coef"),
                       (dict(teacher_every=0), "--teacher-every"), (dict(teacher_stage="multi-10"), "--teacher-stage"),
                       (dict(teacher_channels="both-ways"), "--teacher-channels"),
                       (dict(teacher_samples=10, teacher_batch=256), "--teacher-samples")):
        with pytest.raises(ValueError, match=match):
            TrainConfig(**bad).validate()


def test_the_kl_scale_reaches_the_compiled_step_size_rule(trainers):
    """``update_chunk(..., kl_scale)``: the adaptive rule's KL target times kl_scale, a traced value.
    A tiny target (every minibatch's KL above it but the first's) lowers the step size by 0.9 per
    minibatch, a huge one raises it by 1.1 (up to lr_max)."""
    _, _, without = trainers
    key = jax.random.PRNGKey(5)
    n_mb = PPO.epochs * PPO.minibatches
    _, m_lo = without.update_chunk(without.init(key), 2, None, 1e-9)
    _, m_hi = without.update_chunk(without.init(key), 2, None, 1e9)
    lr0 = PPO.lr
    # an update's first minibatch sees the rollout's own policy: KL exactly 0, below any target (x 1.1)
    per_update = 1.1 * 0.9 ** (n_mb - 1)
    np.testing.assert_allclose(np.asarray(m_lo["lr"]), [lr0 * per_update, lr0 * per_update ** 2], rtol=1e-5)
    np.testing.assert_allclose(np.asarray(m_hi["lr"]), [lr0 * 1.1 ** n_mb, min(PPO.lr_max, lr0 * 1.1 ** (2 * n_mb))],
                               rtol=1e-5)
