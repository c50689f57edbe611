"""The checkpoints shipped in ``checkpoints/``: each loads with ``lstp_jax.checkpoint.load``,
carries its training records, and exports to the numpy runtime with the same actions as Flax."""
from __future__ import annotations

from pathlib import Path

import chex
import jax
import numpy as np
import pytest

from export.__main__ import main as export_main
from export.runtime import Policy
from lstp_jax import checkpoint
from lstp_jax.networks import command_from_action, state_dim

ROOT = Path(__file__).resolve().parents[1] / "checkpoints"
SHIPPED = {"lstp": ("lstp", "hs"), "lstp-a14": ("lstp", "hs"), "lstp-recipe-s1": ("lstp", "hs"),
           "lstp-a34": ("lstp", "hs"), "lstp-a34-s1": ("lstp", "hs"),
           "lstp-a18": ("lstp", "hs"), "lstp-a18-s1": ("lstp", "hs"),
           "lstp-ppo": ("lstp", "hs"), "lstp-ppo-s1": ("lstp", "hs"), "lstp-swap": ("lstp", "hs"),
           "gru": ("gru", "hs"), "cnn": ("cnn", "hs"), "linear": ("linear", "hs"),
           "gru-a7": ("gru", "hs"), "linear-a7": ("linear", "hs"), "cnn-a7": ("cnn", "conventional"),
           "lstp-conventional": ("lstp", "conventional"), "lstp-conventional-a5": ("lstp", "conventional")}
PRE_CHECKSUM = {"gru-a7", "linear-a7", "cnn-a7", "lstp-conventional-a5"}
PARAMS = {  # checkpoint.tree_sha256 of each one's parameters and their count, as the loader before
    # orbax's CheckpointManager (hand-written retention and renames) returned them; attempt 7's
    # comparison networks (session 3; checkpoints/cnn, gru and linear until session 27)
    "cnn-a7": ("ea3ec46dfd4fb831244355ed00953d17bd06cde42750a31788053cd118455d16", 291941),
    "gru-a7": ("b142a0f0ea98e079593801d72ce0bc18a0912bb62550b0e30c8c5fb29f403449", 1087621),
    "linear-a7": ("ab01e5535b71dd6c58f0e3b612e075a9623891b23b90f00cc667bd444c969c32", 758405),
    # attempt 39 (session 27): the comparison networks on the lstp-nav recipe, seed 0, final checkpoints
    # (the log-scale scan and the stall clock: one more state input each)
    "gru": ("51620c21a967a63e8beeb5d03663a44e4cb905c1d57abc311f068d1ad648cdc7", 1087877),
    "cnn": ("95539bad8c6553f3e20367665a13957487057c91ebda58edab8804a89dc46514", 292069),
    "linear": ("58921426eea29c0200e5064badd2fb8ff57ba714ab4fc16258d9377c253134cd", 758661),
    "lstp-a14": ("d16b8e929f2fdb37a37ec7b73281cb39fb435cd6def32887c29fd73ea0806f70", 1350789),  # was checkpoints/lstp
    # session 5's conventional-reward run (checkpoints/lstp-conventional until session 26)
    "lstp-conventional-a5": ("16ae44015da5ad196aa642682bae28a384f41ece79aea14821a7987911758694", 1350789),
    # shipped after the change (attempt 15), digest from the CheckpointManager-era loader
    "lstp-swap": ("69c147e49875e98067c975711b87ce88a0cb53365d6228b43b7cdbb61f82ab51", 1350789),
    # attempt 16 (session 7): the pure-PPO recipe's two runs from scratch (checkpoints/lstp and
    # lstp-recipe-s1 until session 9), digests from the same loader
    "lstp-ppo": ("6abd6da5dc6e204eeb9338f6997c45a4cfd6bf2a63c1783ba9387de6800fc268", 1350789),
    "lstp-ppo-s1": ("1a26e16d980f88f31c8579488eb913736155a90bbf728ea24f43d0177a11fc85", 1350789),
    # attempt 18 (session 9): the recipe with its DAgger warm start, seeds 0 and 1, final checkpoints
    # (checkpoints/lstp and lstp-recipe-s1 until session 24)
    "lstp-a18": ("b09ad5b525182fa7aa74a39f09cdd87e883d29e5d1ea0e1e7d5644ddeea94e45", 1350789),
    "lstp-a18-s1": ("ae5fd5411cb77d79c8b1de8a264ed8d73de27cb4370610dafe9754ed90e0b127", 1350789),
    # attempt 34 (session 25): the recipe with the log-scale scan and the stall clock (256 more
    # parameters: the stall input's kernel row), seeds 1 and 0, final checkpoints (checkpoints/lstp and
    # lstp-recipe-s0 until session 32)
    "lstp-a34-s1": ("d740df438f5f8c62a5e17b00ccc86be95acf02e8414e5c15e9a79d0ff15fb4fe", 1351045),
    "lstp-a34": ("87d9203ed4909dc46d75275c43700756630d5b222c556b2de436b67a9b62cdaa", 1351045),
    # attempt 44 (session 33): the recipe with the geodesic goal term and the 8 m swap stage, seeds 0
    # and 1, final checkpoints
    "lstp": ("f5738c61e510fe642959c61cbadae0955e014630aecd26c08de1d221283bc408", 1351045),
    "lstp-recipe-s1": ("3a7736e3a7c03b319fa8b4b4f88910c6d8047cf5f0197a4ea4f160ac772caaa3", 1351045),
    # attempt 37 (session 26): the recipe with the conventional obstacle reward, seed 0, final checkpoint
    "lstp-conventional": ("3f5443fdbf62f0f1b4186fcd4b1ac8b0898cd9af5cde6ca44e3bc1b7d54c8dde", 1351045),
}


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
    # the parameters: the same values as before, in the tree (and shapes) of the network they are for
    digest, count = PARAMS[name]
    assert checkpoint.tree_sha256(pol.params) == digest
    assert sum(x.size for x in jax.tree.leaves(pol.params)) == count
    f, b = pol.config.lidar.frames, pol.config.lidar.beam_count
    n_state = state_dim(pol.network())  # 5 for a network trained with --stall-input
    assert n_state == (5 if pol.net_kwargs.get("stall_input") else 4)
    fresh = jax.eval_shape(pol.network().init, jax.random.PRNGKey(0), jax.ShapeDtypeStruct((1, f, b), np.float32),
                           jax.ShapeDtypeStruct((1, n_state), np.float32))
    chex.assert_trees_all_equal_shapes_and_dtypes(pol.params, fresh)
    policy, reward = SHIPPED[name]
    assert pol.policy == policy and pol.meta["train_config"]["reward"] == reward
    assert pol.config.reward.obstacle_reward == reward
    assert "python -m lstp_jax.train" in (folder / "command.txt").read_text()
    assert export_main([str(folder), "--out", str(tmp_path / "x")]) == 0
    capsys.readouterr()
    rng = np.random.default_rng(0)
    scans = rng.uniform(0.2, 4.0, (6, f, b)).astype(np.float32)
    goal = np.stack([rng.uniform(0.1, 4.0, 6), rng.uniform(-3, 3, 6)], 1).astype(np.float32)
    vel = np.stack([rng.uniform(0, 1, 6), rng.uniform(-3, 3, 6)], 1).astype(np.float32)
    stall = rng.uniform(0.0, 15.0, (6, 1)).astype(np.float32)  # seconds; the network reads min(s / 10, 1)
    state = np.concatenate([goal, vel] + ([stall] if n_state == 5 else []), 1)
    mean, log_std, value = jax.jit(pol.network().apply)(pol.params, scans, state)
    assert np.all(np.isfinite(mean)) and np.all(np.isfinite(value)) and np.all(np.isfinite(log_std))
    v, w = command_from_action(mean, pol.config.robot.v_max, pol.config.robot.w_max)
    v2, w2 = Policy.load(tmp_path / "x").act(scans, goal, vel, **({"stall": stall[:, 0]} if n_state == 5 else {}))
    np.testing.assert_allclose(v2, np.asarray(v), atol=1e-4)
    np.testing.assert_allclose(w2, np.asarray(w), atol=1e-4)
