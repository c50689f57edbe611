"""The checkpoints shipped in ``checkpoints/``: each loads with ``lstp_jax.checkpoint.load``,
carries its training records, and exports to the numpy runtime with the same actions as Flax."""
from __future__ import annotations

from pathlib import Path

import jax
import numpy as np
import pytest

from export.__main__ import main as export_main
from export.runtime import Policy
from lstp_jax import checkpoint
from lstp_jax.networks import command_from_action

ROOT = Path(__file__).resolve().parents[1] / "checkpoints"
SHIPPED = {"lstp": ("lstp", "hs"), "lstp-recipe-s1": ("lstp", "hs"), "gru": ("gru", "hs"), "linear": ("linear", "hs"),
           "cnn": ("cnn", "conventional"), "lstp-conventional": ("lstp", "conventional")}
PRE_CHECKSUM = {"gru", "linear", "cnn", "lstp-conventional"}


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_checkpoint_loads_and_exports(name, tmp_path, capsys):
    folder = ROOT / name
    for f in ("TRAINING.md", "config.json", "metrics.csv", "command.txt", "meta.json"):
        assert (folder / f).is_file(), f"{folder / f} missing"
    pol = checkpoint.load(folder)
    if name in PRE_CHECKSUM:  # saved before checksums existed: load applies only the finiteness check
        assert "params_sha256" not in pol.meta
    else:  # saved with a checksum, which load has verified
        assert "params_sha256" in pol.meta
    policy, reward = SHIPPED[name]
    assert pol.policy == policy and pol.meta["train_config"]["reward"] == reward
    assert pol.config.reward.obstacle_reward == reward
    assert "python -m lstp_jax.train" in (folder / "command.txt").read_text()
    assert export_main([str(folder), "--out", str(tmp_path / "x")]) == 0
    capsys.readouterr()
    rng = np.random.default_rng(0)
    f, b = pol.config.lidar.frames, pol.config.lidar.beam_count
    scans = rng.uniform(0.2, 4.0, (6, f, b)).astype(np.float32)
    goal = np.stack([rng.uniform(0.1, 4.0, 6), rng.uniform(-3, 3, 6)], 1).astype(np.float32)
    vel = np.stack([rng.uniform(0, 1, 6), rng.uniform(-3, 3, 6)], 1).astype(np.float32)
    mean, log_std, value = jax.jit(pol.network().apply)(pol.params, scans, np.concatenate([goal, vel], 1))
    assert np.all(np.isfinite(mean)) and np.all(np.isfinite(value)) and np.all(np.isfinite(log_std))
    v, w = command_from_action(mean, pol.config.robot.v_max, pol.config.robot.w_max)
    v2, w2 = Policy.load(tmp_path / "x").act(scans, goal, vel)
    np.testing.assert_allclose(v2, np.asarray(v), atol=1e-4)
    np.testing.assert_allclose(w2, np.asarray(w), atol=1e-4)
