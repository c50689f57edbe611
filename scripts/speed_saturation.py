"""Hypothesis 3 of issue 14: is the policy's speed channel saturated? Deterministic rollouts of a
checkpoint in its own training settings (control rate, reward) in the single-30 and multi-10
worlds; prints how often the pre-tanh speed mean exceeds 2 (tanh' < 0.07), overall and within
0.5 m of an obstacle or robot (the newest frame's shortest beam).

    python scripts/speed_saturation.py checkpoints/lstp [--steps 300] [--seed 3]
"""
from __future__ import annotations

import dataclasses
import sys
from dataclasses import dataclass
from typing import Annotated

import jax
import jax.numpy as jnp
import numpy as np
import tyro

from lstp_jax import checkpoint
from lstp_jax.cli import parse
from lstp_jax.config import preset
from lstp_jax.env import NavEnv
from lstp_jax.ppo import flat_inputs


@dataclass(frozen=True)
class SaturationConfig:
    """``python scripts/speed_saturation.py CKPT``: every field is a flag."""

    ckpt: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="CKPT")]
    """checkpoint or run folder"""
    steps: int = 300
    """steps per rollout"""
    seed: int = 3


def main(argv=None) -> int:
    cfg = parse(SaturationConfig, argv, prog="scripts/speed_saturation.py")
    pol = checkpoint.load(cfg.ckpt)
    net = pol.network()
    for name, envs in (("single-30", 64), ("multi-10", 16)):
        env = NavEnv(dataclasses.replace(pol.config, world=preset(name).world, name=name))
        state, obs = env.batch_reset(jax.random.PRNGKey(cfg.seed), envs)

        @jax.jit
        def roll(state, obs, key):
            def body(carry, k):
                st, ob = carry
                scans, s = flat_inputs(ob)
                mean, _, _ = net.apply(pol.params, scans, s)
                st2, ob2 = env.batch_step(k, st, mean.reshape(st.pos.shape[:2] + (2,)))[:2]
                return (st2, ob2), (mean[..., 0], jnp.min(ob.scans[..., -1, :], -1).reshape(-1))
            return jax.lax.scan(body, (state, obs), jax.random.split(key, cfg.steps))[1]

        m0, nearest = (np.asarray(a).ravel() for a in roll(state, obs, jax.random.PRNGKey(cfg.seed + 1)))
        near = nearest < 0.5
        print(f"{name}: pre-tanh speed mean > 2 in {np.mean(m0 > 2):.1%} of {m0.size} states, "
              f"< -2 in {np.mean(m0 < -2):.1%}; within 0.5 m of something: {np.mean(m0[near] > 2):.1%} of "
              f"{near.sum()}; median {np.median(m0):.2f}")
    print(f"log-std {np.asarray(pol.params['params']['log_std']).round(3).tolist()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
