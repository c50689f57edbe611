"""PPO (SPEC §8) in the PureJaxRL manner: one jitted update = rollout + GAE + epochs x minibatches.

``make_train(env, policy, ppo, num_envs)`` returns a ``Trainer`` with

* ``init(key, params=None)`` -> ``RunnerState`` (network, optimiser, vectorised environments);
* ``update_chunk(runner, num_updates, teacher=None, kl_scale=1.0)`` -> ``(runner, metrics)``:
  ``num_updates`` PPO updates in one compiled ``lax.scan``; ``metrics`` is a dict of (num_updates,)
  arrays (small: reduced inside the jitted function, never the per-step data). ``kl_scale``
  multiplies the KL target of the adaptive step size (a traced value: the trainer's final anneal,
  ``lstp_jax.train`` ``--final-kl-anneal``, changes it without a recompile).

All agents of all environments share one policy and each agent's transitions are its own
trajectory. ``done = terminated | truncated``; a truncated (time-limit) transition is
bootstrapped with the value of its final observation, not treated as terminal. The environment
batch can be sharded over devices (``shard_runner``); ``jit`` then runs data parallel and the
loss means (hence gradients) are averaged over the whole sharded batch.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, NamedTuple, Optional

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from .env import EnvState, NavEnv
from .networks import state_dim
from .types import Observation


@dataclass(frozen=True)
class PPOConfig:
    """PPO hyper-parameters; defaults from SPEC §8 (the original code's)."""

    lr: float = 5e-4
    adam_eps: float = 1e-5
    max_grad_norm: float = 1.0
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_eps: float = 0.2
    vf_clip: float = 0.2
    ent_coef: float = 0.01
    vf_coef: float = 1.0
    epochs: int = 3
    minibatches: int = 8
    rollout_len: int = 256
    norm_adv: bool = True  # advantage normalisation per minibatch
    anneal_lr: bool = False
    """decay lr linearly to 0 over ``total_updates_for_anneal`` updates"""
    total_updates_for_anneal: int = 1000
    """the anneal horizon in updates (``lstp_jax.train`` sets it from --total-steps)"""
    kl_adaptive_lr: bool = True
    """the original code's step-size control (SPEC §8): after every minibatch lr *= kl_lr_down if
    approx-KL > 1.5 target_kl, lr *= kl_lr_up if approx-KL < 0.5 target_kl, then clip to
    [lr_min, lr_max]; ``lr`` is the starting value"""
    target_kl: float = 0.01
    kl_lr_up: float = 1.1
    kl_lr_down: float = 0.9
    lr_min: float = 1e-5
    lr_max: float = 1e-3

    def validate(self) -> "PPOConfig":
        def need(ok, name, v, allowed):
            if not ok:
                raise ValueError(f"config field ppo.{name} = {v!r} is invalid; allowed: {allowed}")
        for n in ("lr", "adam_eps", "max_grad_norm", "clip_eps", "vf_clip"):
            v = getattr(self, n)
            need(isinstance(v, (int, float)) and math.isfinite(v) and v > 0, n, v, "a finite number > 0")
        for n in ("gamma", "gae_lambda"):
            v = getattr(self, n)
            need(0 <= v <= 1, n, v, "[0, 1]")
        for n in ("ent_coef", "vf_coef"):
            v = getattr(self, n)
            need(math.isfinite(v) and v >= 0, n, v, "a finite number >= 0")
        for n in ("epochs", "minibatches", "rollout_len", "total_updates_for_anneal"):
            v = getattr(self, n)
            need(isinstance(v, int) and v >= 1, n, v, "an integer >= 1")
        for n in ("target_kl", "kl_lr_up", "kl_lr_down", "lr_min", "lr_max"):
            v = getattr(self, n)
            need(isinstance(v, (int, float)) and math.isfinite(v) and v > 0, n, v, "a finite number > 0")
        need(self.lr_min <= self.lr_max, "lr_min", self.lr_min, f"<= ppo.lr_max = {self.lr_max}")
        need(self.kl_lr_down <= 1.0 <= self.kl_lr_up, "kl_lr_up", (self.kl_lr_down, self.kl_lr_up),
             "kl_lr_down <= 1 <= kl_lr_up")
        need(not (self.anneal_lr and self.kl_adaptive_lr), "anneal_lr", self.anneal_lr,
             "False while ppo.kl_adaptive_lr is on (pick one step-size rule: --ppo.no-kl-adaptive-lr)")
        return self


@struct.dataclass
class RunnerState:
    params: Any
    opt_state: Any
    env_state: EnvState
    obs: Observation
    key: jax.Array
    update: jax.Array  # () int32 updates done
    ep_return: jax.Array  # (E, A) running return of each agent-episode


class Teacher(NamedTuple):
    """Labelled states of a teacher (``lstp_jax.train``'s ``--teacher-coef``: the planner expert's
    DAgger data on the current policy's rollouts), a fixed-size buffer: ``scans`` (M, F, B),
    ``state`` (M, 4), ``label`` (M, 2) the expert's command in action space (pre-tanh), ``weight``
    (M,) 1 for a filled slot, 0 for padding."""

    scans: jax.Array
    state: jax.Array
    label: jax.Array
    weight: jax.Array


def teacher_loss(params, apply_fn, teacher: Teacher, idx: jax.Array, channels=(1.0, 1.0)) -> jax.Array:
    """The behaviour-cloning term on the teacher's samples ``idx``: the weighted mean squared error
    of the policy mean to the label (the loss of ``lstp_jax.imitation``'s fit), summed over the
    action channels (v, w) with the weights ``channels`` ((1, 0): the speed alone)."""
    mean, _, _ = apply_fn(params, teacher.scans[idx], teacher.state[idx])
    w = teacher.weight[idx]
    err = jnp.sum(jnp.asarray(channels, jnp.float32) * (mean - teacher.label[idx]) ** 2, -1)
    return jnp.sum(w * err) / jnp.maximum(jnp.sum(w), 1.0)


class Transition(NamedTuple):
    scans: jax.Array
    state: jax.Array
    action: jax.Array
    logp: jax.Array
    value: jax.Array
    reward: jax.Array
    done: jax.Array
    live: Optional[jax.Array] = None  # (N,) 1.0 where the agent was active (None: every sample counts)


def flat_inputs(obs: Observation, stall: bool = False) -> tuple[jax.Array, jax.Array]:
    """(E, A, F, B) scans and the (E, A, 4) state [goal distance, heading, v, w] -> network batch
    (E*A, ...); ``stall`` appends ``obs.stall`` as a fifth state entry (``networks.state_dim``)."""
    f, b = obs.scans.shape[-2:]
    scans = obs.scans.reshape(-1, f, b)
    parts = [obs.goal, obs.vel] + ([obs.stall[..., None]] if stall else [])
    state = jnp.concatenate(parts, -1)
    return scans, state.reshape(-1, state.shape[-1])


def gaussian_logp(x: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    z = (x - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z * z - log_std - 0.5 * jnp.log(2 * jnp.pi), axis=-1)


def gaussian_entropy(log_std: jax.Array) -> jax.Array:
    return jnp.sum(log_std + 0.5 * jnp.log(2 * jnp.pi * jnp.e))


def gae(reward: jax.Array, value: jax.Array, done: jax.Array, last_value: jax.Array,
        gamma: float, lam: float) -> tuple[jax.Array, jax.Array]:
    """Generalised advantage estimation over a (T, N) rollout (reverse ``lax.scan``).

    ``reward`` already contains the truncation bootstrap; ``done`` cuts the recursion.
    Returns (advantages, returns), both (T, N).
    """
    def step(carry, xs):
        adv, next_v = carry
        r, v, d = xs
        nd = 1.0 - d.astype(jnp.float32)
        delta = r + gamma * next_v * nd - v
        adv = delta + gamma * lam * nd * adv
        return (adv, v), adv

    _, advs = jax.lax.scan(step, (jnp.zeros_like(last_value), last_value), (reward, value, done), reverse=True)
    return advs, advs + value


def live_mean(x: jax.Array, live: Optional[jax.Array]) -> jax.Array:
    """The mean of ``x`` over the samples where ``live`` is 1 (``jnp.mean`` when ``live`` is None)."""
    if live is None:
        return jnp.mean(x)
    w = live.astype(jnp.float32)
    return jnp.sum(w * x) / jnp.maximum(jnp.sum(w), 1.0)


def ppo_loss(params, apply_fn, batch: Transition, adv: jax.Array, ret: jax.Array, cfg: PPOConfig):
    """Clipped surrogate + clipped value loss - entropy bonus; returns (loss, aux metrics).
    With ``batch.live`` every mean (and the advantage normalisation) is over the live samples only,
    as if the others were not in the minibatch."""
    mean, log_std, value = apply_fn(params, batch.scans, batch.state)
    logp = gaussian_logp(batch.action, mean, log_std)
    log_ratio = logp - batch.logp
    ratio = jnp.exp(log_ratio)
    avg = lambda x: live_mean(x, batch.live)  # noqa: E731
    if cfg.norm_adv:
        mu = avg(adv)
        adv = (adv - mu) / (jnp.sqrt(avg((adv - mu) ** 2)) + 1e-8)
    pg = -avg(jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - cfg.clip_eps, 1 + cfg.clip_eps) * adv))
    v_clip = batch.value + jnp.clip(value - batch.value, -cfg.vf_clip, cfg.vf_clip)
    vf = 0.5 * avg(jnp.maximum((value - ret) ** 2, (v_clip - ret) ** 2))
    ent = gaussian_entropy(log_std)
    loss = pg + cfg.vf_coef * vf - cfg.ent_coef * ent
    aux = {
        "loss/policy": pg, "loss/value": vf, "entropy": ent,
        "approx_kl": avg((ratio - 1.0) - log_ratio),
        "clip_frac": avg((jnp.abs(ratio - 1.0) > cfg.clip_eps).astype(jnp.float32)),
    }
    return loss, aux


_global_norm = getattr(getattr(optax, "tree", None), "norm", None) or optax.global_norm
"""The global L2 norm of a gradient tree (``optax.tree.norm``; ``optax.global_norm`` before 0.2.5, where
it is not deprecated yet): a logged metric only (the clipping is ``optax.clip_by_global_norm``)."""


def make_optimizer(cfg: PPOConfig) -> optax.GradientTransformation:
    if cfg.anneal_lr:
        lr = optax.linear_schedule(cfg.lr, 0.0, cfg.total_updates_for_anneal * cfg.epochs * cfg.minibatches)
    else:
        lr = cfg.lr
    return optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm),
                       optax.inject_hyperparams(optax.adam)(learning_rate=lr, eps=cfg.adam_eps))


def kl_adapt(opt_state, approx_kl: jax.Array, cfg: PPOConfig, scale: jax.Array | float = 1.0):
    """The KL-adaptive step size of SPEC §8 applied to ``make_optimizer``'s learning rate, its KL
    target ``cfg.target_kl`` times ``scale`` (1: the spec's rule, the same thresholds to the bit)."""
    hp = opt_state[1].hyperparams
    lr = hp["learning_rate"]
    lr = jnp.where(approx_kl > (1.5 * cfg.target_kl) * scale, lr * cfg.kl_lr_down,
                   jnp.where(approx_kl < (0.5 * cfg.target_kl) * scale, lr * cfg.kl_lr_up, lr))
    lr = jnp.clip(lr, cfg.lr_min, cfg.lr_max).astype(jnp.asarray(hp["learning_rate"]).dtype)
    inner = opt_state[1]._replace(hyperparams=dict(hp, learning_rate=lr))
    return (opt_state[0], inner) + tuple(opt_state[2:])


@dataclass
class Trainer:
    env: NavEnv
    net: nn.Module
    ppo: PPOConfig
    num_envs: int
    init: Callable
    update_chunk: Callable
    update_fn: Callable  # one update, un-jitted (for tests)
    rollout_fn: Callable  # the rollout part alone, jitted (for benchmarks)


def make_train(env: NavEnv, net: nn.Module, ppo: PPOConfig, num_envs: int, stagger: bool = False,
               teacher_coef: float = 0.0, teacher_batch: int = 256, teacher_channels=(1.0, 1.0)) -> Trainer:
    """Build the pure functions of PPO for ``num_envs`` vectorised copies of ``env``.

    ``stagger``: ``init`` starts each environment's step counter at a random point of
    ``[0, max_steps)``, so that the scene re-draws at ``max_steps`` are spread over the updates
    instead of restarting the whole batch on the same step.

    ``teacher_coef`` > 0: ``update_chunk(runner, n, teacher)`` adds ``teacher_coef`` times
    ``teacher_loss`` on ``teacher_batch`` samples of the ``Teacher`` buffer (drawn uniformly, with
    replacement, from keys of their own: the PPO minibatches are those of a run without it) to every
    minibatch's loss, its (v, w) channels weighted by ``teacher_channels``; ``update_chunk(runner, n)``
    without a teacher is PPO alone.
    """
    ppo = ppo.validate()
    if teacher_coef < 0 or not math.isfinite(teacher_coef):
        raise ValueError(f"teacher_coef = {teacher_coef!r} must be a finite number >= 0")
    tx = make_optimizer(ppo)
    cfg_env = env.config
    A = env.num_agents
    N = num_envs * A
    T = ppo.rollout_len
    if (T * N) % ppo.minibatches:
        raise ValueError(f"rollout_len * num_envs * agents = {T * N} is not divisible by "
                         f"ppo.minibatches = {ppo.minibatches}")
    F, B = cfg_env.lidar.frames, cfg_env.lidar.beam_count
    apply_fn = net.apply
    S = state_dim(net)
    stall = S == 5
    masked = env.static_robots_on  # their samples leave the loss

    def init_impl(key, params, opt_state) -> RunnerState:
        k_net, k_env, k_run = jax.random.split(key, 3)
        if params is None:
            params = net.init(k_net, jnp.zeros((1, F, B)), jnp.zeros((1, S)))
        if opt_state is None:
            opt_state = tx.init(params)
        env_state, obs = env.batch_reset(k_env, num_envs)
        if stagger:
            t0 = jax.random.randint(jax.random.fold_in(k_env, 1), (num_envs,), 0, cfg_env.episode.max_steps)
            env_state = env_state.replace(t=t0.astype(env_state.t.dtype))
        runner = RunnerState(params=params, opt_state=opt_state, env_state=env_state, obs=obs, key=k_run,
                             update=jnp.zeros((), jnp.int32), ep_return=jnp.zeros((num_envs, A)))
        return jax.tree.map(jnp.copy, runner)  # distinct buffers: the runner is donated to update_chunk

    # one program (kept by the persistent compilation cache), not some 350 eager operations that each
    # compile on their own: that took 20-60 s per trainer, longer than tracing the whole update
    init_jit = jax.jit(init_impl)

    def init(key, params=None, opt_state=None) -> RunnerState:
        return init_jit(key, params, opt_state)

    def rollout(runner: RunnerState):
        params = runner.params

        def step(carry, _):
            env_state, obs, key, ep_ret, stats = carry
            key, k_act, k_env = jax.random.split(key, 3)
            scans, st = flat_inputs(obs, stall)
            mean, log_std, value = apply_fn(params, scans, st)
            action = mean + jnp.exp(log_std) * jax.random.normal(k_act, mean.shape)
            logp = gaussian_logp(action, mean, log_std)
            live = env_state.active.reshape(N).astype(jnp.float32) if masked else None
            env_state, next_obs, reward, done, info = env.batch_step(k_env, env_state, action.reshape(num_envs, A, 2))
            trunc = (info["truncated"] & ~info["terminated"]).reshape(N)

            def final_value(_):
                fs, fst = flat_inputs(info["final_obs"], stall)
                return apply_fn(params, fs, fst)[2]

            v_final = jax.lax.cond(jnp.any(trunc), final_value, lambda _: jnp.zeros((N,)), None)
            r = reward.reshape(N)
            r_boot = r + ppo.gamma * v_final * trunc
            ep_ret = ep_ret + reward
            d = done
            # agent-trials (from a fresh start to an arrival or a re-spawn): a clean arrival had no
            # collision since the last fresh start; a re-spawn ends a trial that failed K + 1 times
            clean = info["arrived"] & (env_state.collisions == 0)
            stats = {
                "trial_success": stats["trial_success"] + clean.sum(),
                "trial_end": stats["trial_end"] + (info["arrived"] | info["respawned"]).sum(),
                "arrived": stats["arrived"] + info["arrived"].sum(),
                "collided": stats["collided"] + info["collided"].sum(),
                "trapped": stats["trapped"] + (info["truncated"] & ~info["terminated"]).sum(),
                "ret_sum": stats["ret_sum"] + jnp.where(d, ep_ret, 0.0).sum(),
                "ret_count": stats["ret_count"] + d.sum(),
                "reward_sum": stats["reward_sum"] + reward.sum(),
                "ep_steps_sum": stats["ep_steps_sum"] + jnp.where(info["arrived"], info["ep_steps"], 0).sum(),
            }
            ep_ret = jnp.where(d, 0.0, ep_ret)
            tr = Transition(scans=scans, state=st, action=action, logp=logp, value=value, reward=r_boot,
                            done=done.reshape(N), live=live)
            return (env_state, next_obs, key, ep_ret, stats), tr

        zero = jnp.zeros((), jnp.float32)
        stats0 = {k: zero for k in ("arrived", "collided", "trapped", "ret_sum", "ret_count", "reward_sum",
                                    "ep_steps_sum", "trial_success", "trial_end")}
        carry = (runner.env_state, runner.obs, runner.key, runner.ep_return, stats0)
        (env_state, obs, key, ep_ret, stats), traj = jax.lax.scan(step, carry, None, length=T)
        scans, st = flat_inputs(obs, stall)
        last_value = apply_fn(params, scans, st)[2]
        return env_state, obs, key, ep_ret, stats, traj, last_value

    def update(runner: RunnerState, teacher: Teacher | None, kl_scale: jax.Array | float = 1.0):
        env_state, obs, key, ep_ret, stats, traj, last_value = rollout(runner)
        adv, ret = gae(traj.reward, traj.value, traj.done, last_value, ppo.gamma, ppo.gae_lambda)
        flat = jax.tree.map(lambda x: x.reshape((T * N,) + x.shape[2:]), traj)
        adv_f, ret_f = adv.reshape(-1), ret.reshape(-1)
        mb = T * N // ppo.minibatches

        def epoch(carry, k):
            params, opt_state = carry
            perm = jax.random.permutation(k, T * N).reshape(ppo.minibatches, mb)

            def minibatch(carry, xs):
                params, opt_state = carry
                idx, k_t = xs
                batch = jax.tree.map(lambda x: x[idx], flat)

                def loss_fn(p):
                    loss, aux = ppo_loss(p, apply_fn, batch, adv_f[idx], ret_f[idx], ppo)
                    if teacher is not None:
                        t_idx = jax.random.randint(k_t, (teacher_batch,), 0, teacher.weight.shape[0])
                        lt = teacher_loss(p, apply_fn, teacher, t_idx, teacher_channels)
                        loss = loss + teacher_coef * lt
                        aux = dict(aux, **{"loss/teacher": lt})
                    return loss, aux

                (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(params)
                updates, opt_state = tx.update(grads, opt_state, params)
                params = optax.apply_updates(params, updates)
                aux = dict(aux, loss=loss, grad_norm=_global_norm(grads))
                if ppo.kl_adaptive_lr:
                    opt_state = kl_adapt(opt_state, aux["approx_kl"], ppo, kl_scale)
                return (params, opt_state), aux

            k_teach = jax.random.split(jax.random.fold_in(k, 1), ppo.minibatches)  # unused without a teacher
            return jax.lax.scan(minibatch, (params, opt_state), (perm, k_teach))

        key, k_perm = jax.random.split(key)
        (params, opt_state), aux = jax.lax.scan(epoch, (runner.params, runner.opt_state),
                                                jax.random.split(k_perm, ppo.epochs))
        metrics = jax.tree.map(jnp.mean, aux)
        if masked:  # over the live samples
            wvar = lambda x: live_mean((x - live_mean(x, flat.live)) ** 2, flat.live)  # noqa: E731
            var_y, var_res = wvar(ret_f), wvar(ret_f - flat.value)
        else:
            var_y, var_res = jnp.var(ret_f), jnp.var(ret_f - flat.value)
        metrics["explained_variance"] = jnp.where(var_y > 0, 1.0 - var_res / var_y, 0.0)
        metrics["lr"] = opt_state[1].hyperparams["learning_rate"]
        ends = stats["arrived"] + stats["collided"] + stats["trapped"]
        safe = jnp.maximum(ends, 1.0)
        metrics.update({
            "episodes": ends, "SR": stats["arrived"] / safe, "CR": stats["collided"] / safe,
            "TR": stats["trapped"] / safe,
            "trial_success": stats["trial_success"], "trial_end": stats["trial_end"],
            "return": stats["ret_sum"] / jnp.maximum(stats["ret_count"], 1.0),
            "reward_per_step": stats["reward_sum"] / (T * N),
            "arrival_steps": stats["ep_steps_sum"] / jnp.maximum(stats["arrived"], 1.0),
            "value_mean": flat.value.mean(), "adv_std": adv_f.std(),
            "finite": jnp.all(jnp.array([jnp.isfinite(x).all() for x in jax.tree.leaves(params)])),
        })
        runner = RunnerState(params=params, opt_state=opt_state, env_state=env_state, obs=obs, key=key,
                             update=runner.update + 1, ep_return=ep_ret)
        return runner, metrics

    def update_chunk(runner: RunnerState, num_updates: int, teacher: Teacher | None = None,
                     kl_scale: jax.Array | float = 1.0):
        if teacher is not None and teacher_coef == 0:
            teacher = None  # a teacher with no weight is PPO alone
        return jax.lax.scan(lambda r, _: update(r, teacher, kl_scale), runner, None, length=num_updates)

    chunk_jit = jax.jit(update_chunk, static_argnums=1, donate_argnums=0)

    def update_chunk_f32(runner: RunnerState, num_updates: int, teacher: Teacher | None = None,
                         kl_scale: jax.Array | float = 1.0):
        # one float32 signature whatever the caller passes: a new kl_scale is a new value, not a recompile
        return chunk_jit(runner, num_updates, teacher, jnp.asarray(kl_scale, jnp.float32))

    return Trainer(env=env, net=net, ppo=ppo, num_envs=num_envs, init=init,
                   update_chunk=update_chunk_f32,
                   update_fn=lambda runner, teacher=None, kl_scale=1.0: update(runner, teacher, kl_scale),
                   rollout_fn=jax.jit(lambda r: rollout(r)[4]))


def shard_runner(runner: RunnerState, devices=None) -> RunnerState:
    """Place the environment batch (leading axis of env_state/obs/ep_return) across ``devices``
    and replicate the rest; ``jit`` then runs the update data-parallel."""
    from jax.sharding import Mesh, NamedSharding, PartitionSpec as P
    devices = jax.devices() if devices is None else devices
    mesh = Mesh(np.array(devices), ("data",))
    rep = NamedSharding(mesh, P())
    dat = NamedSharding(mesh, P("data"))
    num_envs = runner.ep_return.shape[0]
    if num_envs % len(devices):
        raise ValueError(f"num_envs = {num_envs} must be divisible by the number of devices ({len(devices)})")
    put = lambda tree, s: jax.tree.map(lambda x: jax.device_put(x, s), tree)
    return RunnerState(params=put(runner.params, rep), opt_state=put(runner.opt_state, rep),
                       env_state=put(runner.env_state, dat), obs=put(runner.obs, dat),
                       key=jax.device_put(runner.key, rep), update=jax.device_put(runner.update, rep),
                       ep_return=jax.device_put(runner.ep_return, dat))
