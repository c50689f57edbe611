"""The planner expert as a teacher through PPO (``lstp_jax.train --teacher-coef``; not in the paper).

DAgger inside the PPO loop: every ``--teacher-every`` updates, ``TeacherBuffer.refresh`` lets the
current policy drive ``--teacher-episodes`` fresh scenes of ``--teacher-stage`` (its Gaussian mean,
evaluation mode, the run's own environment config: control rate, noise, frame stack), the planner
expert (``lstp_jax.expert``, privileged: it knows the obstacles) labels every state the policy
visits, and the newest ``--teacher-samples`` labelled states are kept in a fixed-size buffer. PPO adds
``teacher_coef * ppo.teacher_loss`` on a sample of that buffer to every minibatch's loss
(``ppo.make_train``), so the expert's way through the clutter keeps being taught after the warm
start, on the states the policy reaches itself.

The collection reuses the DAgger warm start's pieces (``imitation.make_collector``,
``imitation.to_samples``, ``expert.plan_fields``); only the planning is on the host (scipy's
Dijkstra, ~0.2 s a scene).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .config import Config
from .expert import ExpertConfig, plan_fields, sample_scenes
from .networks import state_dim
from .ppo import Teacher


class TeacherBuffer:
    """The teacher's labelled states (numpy ring buffer of ``size`` samples) and its collector."""

    def __init__(self, env_config: Config, net, size: int, episodes: int, rollout_steps: int,
                 expert: ExpertConfig = ExpertConfig()):
        from .imitation import ImitationConfig, make_collector
        if env_config.world.num_agents != 1:
            raise ValueError(f"the teacher's stage must have one robot (the planner expert ignores the others); "
                             f"{env_config.name} has {env_config.world.num_agents}")
        self.env_config = env_config
        self.episodes = int(episodes)
        self.expert = expert
        icfg = ImitationConfig(rollout_steps=int(rollout_steps), max_steps=int(env_config.episode.max_steps),
                               expert=expert)
        self._collect = make_collector(icfg, net, env_config)
        lid = env_config.lidar
        self.size = int(size)
        self.scans = np.zeros((self.size, lid.frames, lid.beam_count), np.float32)
        self.state = np.zeros((self.size, state_dim(net)), np.float32)
        self.label = np.zeros((self.size, 2), np.float32)
        self.weight = np.zeros((self.size,), np.float32)
        self.filled = 0  # valid samples
        self._next = 0  # ring position of the next write

    def refresh(self, params, key: jax.Array) -> dict:
        """One collection with ``params``: returns {"samples": added, "arrived": fraction of the
        scenes whose robot arrived, "collided": ... collided}."""
        k_scene, k_run = jax.random.split(key)
        scenes = sample_scenes(self.env_config, k_scene, self.episodes)
        fields = plan_fields(scenes, self.env_config, self.expert)
        rec = self._collect(params, scenes, fields, 0.0, k_run)
        m = rec["active"]
        scans, state, label = rec["scans"][m], rec["state"][m], rec["label"][m]
        n = min(len(label), self.size)
        scans, state, label = scans[-n:], state[-n:], label[-n:]
        at = (self._next + np.arange(n)) % self.size
        self.scans[at], self.state[at], self.label[at], self.weight[at] = scans, state, label, 1.0
        self._next = int((self._next + n) % self.size)
        self.filled = min(self.size, self.filled + n)
        return {"samples": int(n), "arrived": float(rec["arrived"].any(0).mean()),
                "collided": float(rec["collided"].any(0).mean())}

    def arrays(self) -> Teacher:
        """The buffer as the ``ppo.Teacher`` the update takes (padding slots weigh 0)."""
        return Teacher(scans=jnp.asarray(self.scans), state=jnp.asarray(self.state),
                       label=jnp.asarray(self.label), weight=jnp.asarray(self.weight))
