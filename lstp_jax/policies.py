"""Policies to evaluate: ``PolicySpec`` (a label, its kind, params, network and training
config), ``resolve_policy`` (``"orca"``, a run / checkpoint folder, a ``LoadedPolicy`` or a
``PolicySpec``) and ``make_actor`` (the batched physical (v, w) commands of a policy: the
deterministic Gaussian mean, or a sample, of a network; NH-ORCA on exact positions, velocities,
goals and obstacle geometry)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp

from . import metrics
from .checkpoint import CheckpointError, LoadedPolicy
from .config import Config
from .dynamics import command_from_action
from .networks import state_dim
from .orca import OrcaConfig, orca_command
from .ppo import flat_inputs


@dataclass
class PolicySpec:
    """What ``evaluate_policy`` needs of a policy: a label, its kind, params, training config."""

    label: str
    kind: str  # "orca" or a network type (lstp, gru, linear, cnn)
    config: Config | None = None  # training environment config (None: the protocol preset's)
    params: Any = None
    net: Any = None
    path: str | None = None
    orca: OrcaConfig | None = None


def _run_name(path: Path) -> str:
    p = Path(path).absolute()
    if p.parent.name == "checkpoints" and p.name.startswith("step_"):  # RUN/checkpoints/step_N
        return f"{p.parent.parent.name}/{p.name}"
    return p.name


def resolve_policy(policy: Any) -> PolicySpec:
    """``"orca"``, a path (run or checkpoint folder), a ``LoadedPolicy`` or a ``PolicySpec``.

    Raises ``CheckpointError`` (naming the path) for a checkpoint that is missing or broken."""
    if isinstance(policy, PolicySpec):
        return policy
    if isinstance(policy, OrcaConfig):
        return PolicySpec(label="NH-ORCA", kind="orca", orca=policy)
    if isinstance(policy, str) and policy.lower() in ("orca", "nh-orca"):
        return PolicySpec(label="NH-ORCA", kind="orca")
    if isinstance(policy, LoadedPolicy):
        lp = policy
    else:
        from .checkpoint import load
        lp = load(policy)
    label = f"{metrics.POLICY_LABELS.get(lp.policy, lp.policy)} ({_run_name(lp.path)})"
    try:
        net = lp.network()
    except Exception as e:  # unknown policy type or kwargs
        raise CheckpointError(f"checkpoint {str(lp.path)!r}: cannot build its network ({e})") from None
    return PolicySpec(label=label, kind=lp.policy, config=lp.config, params=lp.params, net=net,
                      path=str(lp.path))


def make_actor(spec: PolicySpec, cfg: Config, stochastic: bool = False) -> Callable:
    """``act(params, keys (E,), state, obs) -> cmd (E, A, 2)`` physical (v, w) commands."""
    rb = cfg.robot
    if spec.kind == "orca":
        ocfg = (spec.orca or OrcaConfig(time_step=rb.dt)).validate()

        def act(params, keys, state, obs):
            vxy = state.vel[..., :1] * jnp.stack([jnp.cos(state.yaw), jnp.sin(state.yaw)], -1)

            def one(s, v):
                return orca_command(s.pos, s.yaw, v, s.goal, s.active, s.scene.obstacles, rb.radius,
                                    rb.v_max, rb.w_max, ocfg)

            return jax.vmap(one)(state, vxy)

        return act

    net = spec.net

    def act(params, keys, state, obs):
        e, a = state.pos.shape[:2]
        scans, st = flat_inputs(obs, state_dim(net) == 5)
        mean, log_std, _ = net.apply(params, scans, st)
        mean = mean.reshape(e, a, 2)
        if stochastic:
            noise = jax.vmap(lambda k: jax.random.normal(k, (a, 2)))(keys)
            mean = mean + jnp.exp(log_std) * noise
        return command_from_action(mean, rb.v_max, rb.w_max)

    return act
