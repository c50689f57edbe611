"""A learning test (not a timing test): one agent, no obstacles, goals >= 3 m away.

PPO must reach a deterministic evaluation success rate >= 0.9 within the step budget.
The training runs at 10 Hz with a small encoder to keep the test short on a 2-core CPU.
"""
import jax
import jax.numpy as jnp

from lstp_jax import checkpoint
from lstp_jax.env import NavEnv
from lstp_jax.ppo import PPOConfig, flat_inputs
from lstp_jax.train import TrainConfig, train


def evaluate_success(lp, episodes=64, seed=123):
    cfg = lp.config.eval_mode()
    env = NavEnv(cfg)
    net = lp.network()
    state, obs = env.batch_reset(jax.random.PRNGKey(seed), episodes)

    @jax.jit
    def run(state, obs):
        def body(carry, k):
            state, obs, arrived, collided = carry
            scans, st = flat_inputs(obs)
            mean, _, _ = net.apply(lp.params, scans, st)
            state, obs, r, d, info = env.batch_step(k, state, mean.reshape(episodes, 1, 2))
            return (state, obs, arrived | info["arrived"], collided | info["collided"]), None
        z = jnp.zeros((episodes, 1), bool)
        keys = jax.random.split(jax.random.PRNGKey(0), cfg.episode.max_steps)
        (state, obs, a, c), _ = jax.lax.scan(body, (state, obs, z, z), keys)
        return a, c

    a, c = run(state, obs)
    return float(a.mean()), float(c.mean())


def test_ppo_learns_to_reach_goals(tmp_path):
    cfg = TrainConfig(preset="single-5", num_obstacles=0, curriculum=False, control_hz=10.0, max_steps=200,
                      net_hidden=32, num_envs=16, total_steps=40 * 512, ppo=PPOConfig(rollout_len=32),
                      out=str(tmp_path / "learn"), progress=False, tensorboard=False, checkpoint_every=1000, seed=1)
    rows = []
    run = train(cfg, progress_fn=rows.append)
    lp = checkpoint.load(run)
    sr, cr = evaluate_success(lp)
    assert sr >= 0.9, (sr, cr, [round(r["return"], 2) for r in rows])
    # and it did learn: the untrained policy (same seed, no updates) does far worse
    lp0 = checkpoint.load(train(TrainConfig(**{**cfg.__dict__, "total_steps": 1, "out": str(tmp_path / "zero")})))
    sr0, _ = evaluate_success(lp0)
    assert sr0 < 0.5 and sr > sr0 + 0.4
