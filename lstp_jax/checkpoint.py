"""Orbax checkpoints with their config and metadata beside them; atomic writes; clear errors.

A run folder looks like::

    RUN/
      config.json            the training command's full config (TrainConfig + env + ppo)
      command.txt            the exact command line
      metrics.csv            one row per PPO update
      tb/                    TensorBoard event files
      checkpoints/
        step_000000123/      one complete checkpoint (update 123)
          params/            orbax: the policy parameters (a dict of arrays)
          runner/            orbax: the whole runner (optimiser, environments, RNG) for --resume
          meta.json          step, stage, policy, network kwargs, env config, hash, checksums, ...

A checkpoint is first written under ``checkpoints/.tmp-...`` and renamed into place only once
complete, so a kill during a save never leaves a checkpoint that loads half.
``load(path)`` accepts a run folder (its newest checkpoint) or one checkpoint folder.

Integrity: ``save`` records ``params_sha256`` and ``runner_sha256`` in ``meta.json``, sha256
digests of the saved arrays' values (``tree_sha256``: every leaf's dtype, shape and bytes in
tree order, so they do not depend on orbax's file layout). ``load`` and ``restore_runner``
recompute them and refuse a checkpoint whose arrays differ (a flipped byte, a truncated or
replaced file); ``load`` also refuses non-finite parameters. Checkpoints written before the
checksums existed (the shipped ``checkpoints/*/``) have none: for them only the finiteness
check applies.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import numpy as np

from .cli import json_default
from .config import Config


class CheckpointError(RuntimeError):
    """A checkpoint that is missing, incomplete or does not load."""


@dataclass
class LoadedPolicy:
    policy: str  # lstp | gru | linear | cnn
    params: Any  # Flax params for make_network(policy, **net_kwargs)
    config: Config  # the environment config of the stage it was trained on
    meta: dict
    net_kwargs: dict
    path: Path

    def network(self):
        from .networks import make_network
        return make_network(self.policy, **self.net_kwargs)


def config_hash(d: dict) -> str:
    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


def _checkpointer():
    import orbax.checkpoint as ocp
    return ocp.StandardCheckpointer()


def save(run_dir: str | Path, update: int, params: Any, runner: Any, meta: dict, keep: int = 3) -> Path:
    """Write checkpoint ``update`` atomically and keep the newest ``keep`` checkpoints."""
    root = Path(run_dir).absolute() / "checkpoints"
    root.mkdir(parents=True, exist_ok=True)
    final = root / f"step_{update:09d}"
    tmp = root / f".tmp-step_{update:09d}-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    ck = _checkpointer()
    params, runner = jax.device_get((params, runner))
    meta = {**meta, "params_sha256": tree_sha256(params)}
    ck.save(tmp / "params", params)
    if runner is not None:
        meta["runner_sha256"] = tree_sha256(runner)
        ck.save(tmp / "runner", runner)
    ck.wait_until_finished()
    (tmp / "meta.json").write_text(json.dumps(meta, indent=2, sort_keys=True, default=json_default))
    if final.exists():
        shutil.rmtree(final)
    os.rename(tmp, final)  # atomic on one file system
    done = sorted(p for p in root.iterdir() if p.name.startswith("step_"))
    for old in done[:-keep] if keep else []:
        shutil.rmtree(old, ignore_errors=True)
    return final


def _short(e: Exception, n: int = 300) -> str:
    """An exception's message on one line, cut to ``n`` characters."""
    msg = " ".join(str(e).split())
    return msg if len(msg) <= n else msg[:n] + " ..."


def _quiet_closed_loop() -> None:
    """After a failed orbax restore, tensorstore reads still in flight complete on a closed asyncio
    loop and each prints a 'RuntimeError: Event loop is closed' traceback (via
    ``sys.unraisablehook``). Drop exactly those; every other unraisable error still prints."""
    import sys
    if getattr(sys.unraisablehook, "lstp_quiet", False):
        return
    previous = sys.unraisablehook

    def hook(u):
        if isinstance(u.exc_value, RuntimeError) and str(u.exc_value) == "Event loop is closed":
            return
        previous(u)

    hook.lstp_quiet = True
    sys.unraisablehook = hook


def _leaf_array(x) -> np.ndarray:
    if jax.dtypes.issubdtype(getattr(x, "dtype", np.float32), jax.dtypes.prng_key):
        x = jax.random.key_data(x)
    return np.ascontiguousarray(np.asarray(x))


def tree_sha256(tree: Any) -> str:
    """sha256 (hex) of a pytree's array values: each leaf's dtype, shape and bytes, in tree order."""
    h = hashlib.sha256()
    for leaf in jax.tree.leaves(tree):
        a = _leaf_array(leaf)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _check_sum(ckpt: Path, meta: dict, key: str, tree: Any, what: str) -> None:
    want = meta.get(key)
    if want is not None and tree_sha256(tree) != want:
        raise CheckpointError(f"corrupt checkpoint {str(ckpt)!r}: {what}/ does not match the checksum recorded "
                              f"when it was saved (meta.json {key}): its files were changed or damaged; use "
                              f"another checkpoint (an earlier checkpoints/step_*) or retrain")


def check_finite(ckpt: Path, params: Any) -> None:
    """Raise CheckpointError naming the first parameter with non-finite values."""
    for path, leaf in jax.tree_util.tree_leaves_with_path(params):
        a = _leaf_array(leaf)
        if a.dtype.kind in "fc" and not np.isfinite(a).all():
            name = "/".join(str(getattr(k, "key", getattr(k, "idx", k))) for k in path)
            raise CheckpointError(f"corrupt checkpoint {str(ckpt)!r}: parameter {name} has "
                                  f"{int(a.size - np.isfinite(a).sum())} non-finite value(s) of {a.size}; "
                                  f"use another checkpoint (an earlier checkpoints/step_*) or retrain")


def clean_partial(run_dir: str | Path) -> list[Path]:
    """Delete the ``checkpoints/.tmp-*`` folders of saves that were interrupted (their process,
    named by the folder's pid suffix, is gone); returns the folders removed."""
    root = Path(run_dir) / "checkpoints"
    gone = []
    for tmp in sorted(root.glob(".tmp-*")) if root.is_dir() else []:
        pid = tmp.name.rsplit("-", 1)[-1]
        if pid.isdigit() and int(pid) != os.getpid() and _alive(int(pid)):
            continue  # another process may be saving right now
        shutil.rmtree(tmp, ignore_errors=True)
        gone.append(tmp)
    return gone


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True
    return True


def latest(path: str | Path) -> Path:
    """The newest complete checkpoint folder of a run folder (or ``path`` itself)."""
    p = Path(path)
    if not p.exists():
        raise CheckpointError(f"checkpoint path {str(p)!r} does not exist")
    if (p / "meta.json").is_file():
        return p
    root = p / "checkpoints" if (p / "checkpoints").is_dir() else p
    cands = sorted(c for c in root.iterdir() if c.is_dir() and c.name.startswith("step_")) if root.is_dir() else []
    cands = [c for c in cands if (c / "meta.json").is_file()]
    if not cands:
        raise CheckpointError(f"no complete checkpoint under {str(p)!r} (expected a run folder with "
                              f"checkpoints/step_*/meta.json or a checkpoint folder)")
    return cands[-1]


def read_meta(ckpt: Path) -> dict:
    try:
        return json.loads((ckpt / "meta.json").read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise CheckpointError(f"corrupt checkpoint {str(ckpt)!r}: meta.json unreadable ({e})") from None


def load(path: str | Path) -> LoadedPolicy:
    """Load the policy of a run folder's newest checkpoint or of one checkpoint folder."""
    ckpt = latest(path)
    meta = read_meta(ckpt)
    for k in ("policy", "env_config", "net_kwargs"):
        if k not in meta:
            raise CheckpointError(f"corrupt checkpoint {str(ckpt)!r}: meta.json lacks {k!r}")
    if not (ckpt / "params").is_dir():
        raise CheckpointError(f"corrupt checkpoint {str(ckpt)!r}: no params/ folder")
    try:
        params = _checkpointer().restore(ckpt.absolute() / "params")
    except Exception as e:  # orbax raises several types for damaged files
        _quiet_closed_loop()
        raise CheckpointError(f"corrupt checkpoint {str(ckpt)!r}: params do not load ({type(e).__name__}: "
                              f"{_short(e)})") from None
    try:
        config = Config.from_dict(meta["env_config"])
    except (ValueError, TypeError) as e:
        raise CheckpointError(f"corrupt checkpoint {str(ckpt)!r}: bad env_config ({e})") from None
    params = jax.tree.map(np.asarray, params)
    _check_sum(ckpt, meta, "params_sha256", params, "params")
    check_finite(ckpt, params)
    return LoadedPolicy(policy=meta["policy"], params=params, config=config, meta=meta,
                        net_kwargs=dict(meta["net_kwargs"]), path=ckpt)


def restore_runner(ckpt: Path, target: Any) -> Any:
    """Restore the full runner of a checkpoint into the structure of ``target``."""
    if not (ckpt / "runner").is_dir():
        raise CheckpointError(f"checkpoint {str(ckpt)!r} has no runner/ state to resume from")
    abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(np.shape(x), x.dtype), target)
    try:
        runner = _checkpointer().restore(ckpt.absolute() / "runner", abstract)
    except Exception as e:
        _quiet_closed_loop()
        raise CheckpointError(f"checkpoint {str(ckpt)!r}: runner state does not load into this "
                              f"configuration or code version ({type(e).__name__}: {_short(e)}); its policy "
                              f"parameters still load (lstp_jax.checkpoint.load, or --init-params to "
                              f"continue training from them)") from None
    _check_sum(ckpt, read_meta(ckpt), "runner_sha256", jax.device_get(runner), "runner")
    return runner
