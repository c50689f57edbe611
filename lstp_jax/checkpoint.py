"""Orbax checkpoints with their config and metadata beside them; clear errors.

A run folder looks like::

    RUN/
      config.json            the training command's full config (TrainConfig + env + ppo)
      command.txt            the exact command line
      metrics.csv            one row per PPO update
      tb/                    TensorBoard event files
      checkpoints/           an orbax ``CheckpointManager`` directory
        step_000000123/      one complete checkpoint (update 123), three orbax items:
          params/            the policy parameters (a dict of arrays)
          runner/            the whole runner (optimiser, environments, RNG) for --resume
          meta/meta.json     step, stage, policy, network kwargs, env config, hash, checksums, ...

``save`` hands the step to orbax's ``CheckpointManager``, which writes it under a temporary name
and renames it into place once complete (so a kill during a save never leaves a checkpoint that
loads half), keeps the newest ``keep`` steps and finds the latest one; ``clean_partial`` lets it
delete the temporary folders of interrupted saves.

Two layouts load (``load``, ``read_meta``, ``restore_runner``; ``meta_file`` says where the
metadata of either is):

* the manager's step folders above (``meta/meta.json``), written since orbax's CheckpointManager
  keeps the run's checkpoints;
* flat folders: ``params/``, [``runner/``] and ``meta.json`` side by side. The shipped
  ``checkpoints/*/`` are flat (``scripts/ship_checkpoint.py`` writes them so), and so are the
  ``step_*`` folders of runs saved before the manager (hand-written retention and renames, with
  ``checkpoints/.tmp-*-PID`` partial saves, which ``clean_partial`` still removes); such runs
  also resume, and a resumed one holds both layouts until retention drops the old steps.

``load(path)`` accepts a run folder (its newest checkpoint) or one checkpoint folder.

Integrity: ``save`` records ``params_sha256`` and ``runner_sha256`` in the metadata, sha256
digests of the saved arrays' values (``tree_sha256``: every leaf's dtype, shape and bytes in
tree order, so they do not depend on orbax's file layout). ``load`` and ``restore_runner``
recompute them and refuse a checkpoint whose arrays differ (a flipped byte, a truncated or
replaced file); ``load`` also refuses non-finite parameters. Checkpoints written before the
checksums existed (four of the shipped ``checkpoints/*/``) have none: for them only the finiteness
check applies.
"""
from __future__ import annotations

import functools
import hashlib
import json
import os
import shutil
import threading
import time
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


STEP_PREFIX, STEP_DIGITS = "step", 9
"""Step folders are ``step_000000123`` (the manager's names match those of the older runs)."""
META_ITEM, META_NAME = "meta", "meta.json"


def _ocp():
    import orbax.checkpoint as ocp
    return ocp


def _checkpointer():
    return _ocp().StandardCheckpointer()


def _manager(root: Path, keep: int | None = None, saving: bool = False):
    """An orbax CheckpointManager over ``root`` (``RUN/checkpoints``): synchronous saves, the newest
    ``keep`` steps kept (None or 0: all), ``step_%09d`` folders with the items params, runner and
    meta. Only with ``saving`` does it create ``root`` and delete the temporary folders of
    interrupted saves (awaited before its save), so that a look-up never removes the folder of a
    save in progress in another process. (Look-ups do not use ``read_only``: that option logs two
    warnings on every use, and a manager writes nothing until ``save``.)"""
    ocp = _ocp()
    _quiet_flat_steps()
    options = ocp.CheckpointManagerOptions(
        max_to_keep=keep or None, step_prefix=STEP_PREFIX, step_format_fixed_length=STEP_DIGITS,
        enable_async_checkpointing=False, create=saving, cleanup_tmp_directories=saving)
    handlers = {"params": ocp.StandardCheckpointHandler(), "runner": ocp.StandardCheckpointHandler(),
                META_ITEM: ocp.JsonCheckpointHandler(filename=META_NAME)}
    return ocp.CheckpointManager(root, options=options, item_handlers=handlers)


def _quiet_flat_steps() -> None:
    """Orbax warns once per flat step folder (a run saved before the manager) that it lacks the
    manager's ``_CHECKPOINT_METADATA``; those folders are expected, so drop exactly that warning."""
    import logging
    log = logging.getLogger("absl")
    if any(getattr(f, "lstp_quiet", False) for f in log.filters):
        return

    def keep(record: logging.LogRecord) -> bool:
        msg = record.getMessage()
        return not (msg.startswith("Metadata file does not exist") and msg.endswith("_CHECKPOINT_METADATA"))

    keep.lstp_quiet = True
    log.addFilter(keep)


def save(run_dir: str | Path, update: int, params: Any, runner: Any, meta: dict, keep: int = 3) -> Path:
    """Write checkpoint ``update`` atomically (orbax CheckpointManager) and keep the newest
    ``keep`` checkpoints (0: all). A checkpoint of the same update already there is replaced."""
    ocp = _ocp()
    root = Path(run_dir).absolute() / "checkpoints"
    params, runner = jax.device_get((params, runner))
    meta = {**meta, "params_sha256": tree_sha256(params)}
    items = {"params": ocp.args.StandardSave(params)}
    if runner is not None:
        meta["runner_sha256"] = tree_sha256(runner)
        items["runner"] = ocp.args.StandardSave(runner)
    # the manager's JSON item takes plain JSON types: numpy values and paths become numbers and strings
    items[META_ITEM] = ocp.args.JsonSave(json.loads(json.dumps(meta, sort_keys=True, default=json_default)))
    manager = _manager(root, keep=keep, saving=True)
    before, done = set(threading.enumerate()), False
    try:
        if update in manager.all_steps():
            manager.delete(update)
        # force: the manager would skip a step below its newest one (after a resume from an earlier step)
        manager.save(update, args=ocp.args.Composite(**items), force=True)
        manager.wait_until_finished()
        done = True
    finally:
        manager.close()
        if not done:
            _drain_writers(before)
    return root / f"{STEP_PREFIX}_{update:0{STEP_DIGITS}d}"


WRITER_JOIN_S = 120.0
"""How long a failed save waits for its item writers still in flight (``_drain_writers``)."""


def _drain_writers(before: set) -> None:
    """When one item of a save raises, orbax's composite save gives up at once while the other
    items' writer threads (tensor writes, their metadata after commit) are still running, and they
    go on filling the partial ``.orbax-checkpoint-tmp`` folder after the exception. Join every thread
    this save started, so that no writer outlives the failed save and a clean-up after it is final."""
    deadline = time.monotonic() + WRITER_JOIN_S
    for t in threading.enumerate():
        if t not in before and t is not threading.current_thread() and not t.daemon:
            t.join(max(0.0, deadline - time.monotonic()))


def _short(e: Exception, n: int = 300) -> str:
    """An exception's message on one line, cut to ``n`` characters."""
    msg = " ".join(str(e).split())
    return msg if len(msg) <= n else msg[:n] + " ..."


def _closed_loop(exc: BaseException | None) -> bool:
    return isinstance(exc, RuntimeError) and str(exc) == "Event loop is closed"


def _quiet_closed_loop() -> None:
    """After a failed orbax restore, tensorstore reads still in flight complete on a closed asyncio
    loop, and each prints a 'RuntimeError: Event loop is closed' traceback: through
    ``sys.unraisablehook``, or (a callback run on one of tensorstore's own threads, which calls
    ``PyErr_Print``) through ``sys.excepthook``. Drop exactly those in both hooks; every other
    error still prints."""
    import sys
    if not getattr(sys.unraisablehook, "lstp_quiet", False):
        previous_unraisable = sys.unraisablehook

        def unraisable(u):
            if not _closed_loop(u.exc_value):
                previous_unraisable(u)

        unraisable.lstp_quiet = True
        sys.unraisablehook = unraisable
    if not getattr(sys.excepthook, "lstp_quiet", False):
        previous_except = sys.excepthook

        def excepthook(kind, value, tb):
            if not _closed_loop(value):
                previous_except(kind, value, tb)

        excepthook.lstp_quiet = True
        sys.excepthook = excepthook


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
    """Delete the partial folders of saves that were interrupted; returns the folders removed.

    Orbax's (``step_*.orbax-checkpoint-tmp-*``, as orbax recognises them; the manager would also
    delete them before its next save, silently); the older ``checkpoints/.tmp-*-PID`` of runs
    saved before the manager once their process is gone."""
    root = Path(run_dir).absolute() / "checkpoints"
    if not root.is_dir():
        return []
    gone = [root / name for name in _ocp().step.tmp_checkpoints(root)]
    for tmp in gone:
        shutil.rmtree(tmp, ignore_errors=True)
    for tmp in sorted(root.glob(".tmp-*")):
        pid = tmp.name.rsplit("-", 1)[-1]
        if pid.isdigit() and int(pid) != os.getpid() and _alive(int(pid)):
            continue  # another process may be saving right now
        shutil.rmtree(tmp, ignore_errors=True)
        gone.append(tmp)
    return sorted(gone)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True
    return True


def meta_file(ckpt: str | Path) -> Path:
    """The metadata file of a checkpoint folder: ``meta/meta.json`` (a CheckpointManager step) or
    ``meta.json`` (a flat folder: shipped, or a step of a run saved before the manager)."""
    ckpt = Path(ckpt)
    flat = ckpt / META_NAME
    return flat if flat.is_file() else ckpt / META_ITEM / META_NAME


def is_checkpoint(path: str | Path) -> bool:
    """Whether ``path`` is one checkpoint folder (of either layout), not a run folder."""
    return meta_file(path).is_file()


def complete_checkpoints(run: str | Path) -> list[Path]:
    """The complete checkpoint folders of a run folder (or of its ``checkpoints/``), oldest first:
    the CheckpointManager's steps that hold their metadata (a step folder without one, damaged or
    not written by this code, is passed over)."""
    p = Path(run)
    root = p / "checkpoints" if (p / "checkpoints").is_dir() else p
    if not root.is_dir():
        return []
    manager = _manager(root.absolute())
    try:
        steps = sorted(manager.all_steps())
    finally:
        manager.close()
    return [ck for ck in (root / f"{STEP_PREFIX}_{s:0{STEP_DIGITS}d}" for s in steps) if is_checkpoint(ck)]


def latest(path: str | Path) -> Path:
    """The newest complete checkpoint folder of a run folder (``complete_checkpoints``), or
    ``path`` itself when it is one checkpoint folder."""
    p = Path(path)
    if not p.exists():
        raise CheckpointError(f"checkpoint path {str(p)!r} does not exist")
    if is_checkpoint(p):
        return p
    found = complete_checkpoints(p)
    if found:
        return found[-1]
    raise CheckpointError(f"no complete checkpoint under {str(p)!r} (expected a run folder with "
                          f"checkpoints/step_* or a checkpoint folder)")


def read_meta(ckpt: Path) -> dict:
    """The metadata of a checkpoint folder of either layout (``meta_file``)."""
    try:
        return json.loads(meta_file(ckpt).read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise CheckpointError(f"corrupt checkpoint {str(ckpt)!r}: {_meta_name(ckpt)} unreadable ({e})") from None


def _meta_name(ckpt: Path) -> str:
    return meta_file(ckpt).relative_to(ckpt).as_posix()


def load(path: str | Path) -> LoadedPolicy:
    """Load the policy of a run folder's newest checkpoint or of one checkpoint folder."""
    ckpt = latest(path)
    meta = read_meta(ckpt)
    for k in ("policy", "env_config", "net_kwargs"):
        if k not in meta:
            raise CheckpointError(f"corrupt checkpoint {str(ckpt)!r}: {_meta_name(ckpt)} lacks {k!r}")
    if not (ckpt / "params").is_dir():
        raise CheckpointError(f"corrupt checkpoint {str(ckpt)!r}: no params/ folder")
    _quiet_closed_loop()  # before the restore: a late callback can print as soon as orbax's loop closes
    try:
        params = _checkpointer().restore(ckpt.absolute() / "params")
    except Exception as e:  # orbax raises several types for damaged files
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
    shapes = lambda tree: jax.tree.map(lambda x: jax.ShapeDtypeStruct(np.shape(x), x.dtype), tree)  # noqa: E731
    _quiet_closed_loop()
    try:
        runner = _checkpointer().restore(ckpt.absolute() / "runner", shapes(target))
    except Exception as e:
        for drop_state, drop_obs in LEGACY_LAYOUTS:  # a runner saved before fields were added, newest first
            legacy = _legacy_layout(target, drop_state, drop_obs)
            if legacy is None:
                continue
            try:
                old = _checkpointer().restore(ckpt.absolute() / "runner", shapes(legacy))
            except Exception:
                continue
            _check_sum(ckpt, read_meta(ckpt), "runner_sha256", jax.device_get(old), "runner")
            return _with_added_fields(old, target)
        raise CheckpointError(f"checkpoint {str(ckpt)!r}: runner state does not load into this "
                              f"configuration or code version ({type(e).__name__}: {_short(e)}); its policy "
                              f"parameters still load (lstp_jax.checkpoint.load, or --init-params to "
                              f"continue training from them)") from None
    _check_sum(ckpt, read_meta(ckpt), "runner_sha256", jax.device_get(runner), "runner")
    return runner


STALL_CLOCK_FIELDS = ("best_dist", "stall")
"""The ``EnvState`` fields the stall clock added (session 23), beside ``Observation.stall``; a runner
saved before them resumes with the clock restarted (``best_dist`` = the goal distance, ``stall`` = 0),
as at a fresh start."""
GEODESIC_FIELDS = ("geo_field", "geo_goal", "geo_wait")
"""The ``EnvState`` fields of the geodesic goal term (session 27); a runner saved before them
resumes with no field yet (``geo_goal`` at ``geodesic.NO_GOAL``: each agent's field is made at its next steps)."""
LEGACY_LAYOUTS = ((GEODESIC_FIELDS, ()), (STALL_CLOCK_FIELDS + GEODESIC_FIELDS, ("stall",)))
"""(``EnvState`` fields, ``Observation`` fields) absent from runners of older code, newest first."""


@functools.lru_cache(maxsize=None)
def _layout_without(name: str, fields: tuple[str, ...]):
    """A flax struct dataclass with ``fields`` in this order: a state type as it was before a field was added."""
    from flax import struct
    return struct.dataclass(type(name, (), {"__annotations__": {k: Any for k in fields}}))


def _strip(x: Any, drop: tuple[str, ...], name: str) -> Any:
    import dataclasses as dc
    fields = tuple(f.name for f in dc.fields(x) if f.name not in drop)
    return _layout_without(name, fields)(**{k: getattr(x, k) for k in fields})


def _legacy_layout(target: Any, drop_state: tuple[str, ...], drop_obs: tuple[str, ...]) -> Any:
    """``target`` (a ``ppo.RunnerState``) in the layout of a run saved before ``drop_state`` /
    ``drop_obs`` existed; None if ``target`` has no environment state with them."""
    es, obs = getattr(target, "env_state", None), getattr(target, "obs", None)
    if es is None or obs is None or not all(hasattr(es, k) for k in drop_state) or \
            not all(hasattr(obs, k) for k in drop_obs):
        return None
    tag = "Before" + "".join(k.title().replace("_", "") for k in drop_state)
    return target.replace(env_state=_strip(es, drop_state, "EnvState" + tag),
                          obs=_strip(obs, drop_obs, "Observation" + tag) if drop_obs else obs)


def _with_added_fields(old: Any, target: Any) -> Any:
    """A runner restored in an older layout, in ``target``'s: the stall clock restarted, no geodesic
    field yet (the values of a fresh start)."""
    import dataclasses as dc

    from .geodesic import NO_GOAL
    es, obs, tes = old.env_state, old.obs, target.env_state
    kw = {f.name: getattr(es, f.name) for f in dc.fields(es)}
    lead = np.shape(es.dist)
    if "stall" not in kw:
        kw.update(best_dist=np.asarray(es.dist), stall=np.zeros(lead, np.asarray(tes.stall).dtype))
    if "geo_field" not in kw:
        kw.update(geo_field=np.zeros(np.shape(tes.geo_field), np.asarray(tes.geo_field).dtype),
                  geo_goal=np.full(np.shape(tes.geo_goal), NO_GOAL, np.asarray(tes.geo_goal).dtype),
                  geo_wait=np.zeros(np.shape(tes.geo_wait), np.asarray(tes.geo_wait).dtype))
    okw = {f.name: getattr(obs, f.name) for f in dc.fields(obs)}
    if "stall" not in okw:
        okw.update(stall=np.zeros(lead, np.asarray(target.obs.stall).dtype))
    return old.replace(env_state=type(tes)(**kw), obs=type(target.obs)(**okw))


def tail(run: str | Path, last: int, skip: int = 0) -> list[Path]:
    """The ``last`` consecutive complete checkpoints of ``run`` that end ``skip`` checkpoints
    before its newest (``skip`` 0: the newest ``last``), oldest first."""
    if last < 1 or skip < 0:
        raise CheckpointError(f"a tail of {last} checkpoint(s) ending {skip} before the newest is invalid; "
                              f"allowed: last >= 1, skip >= 0")
    steps = complete_checkpoints(run)
    if len(steps) < last + skip:
        what = f"{last} checkpoint(s)" + (f" with {skip} newer one(s) after them" if skip else "")
        raise CheckpointError(f"{run} has {len(steps)} complete checkpoint(s); {what} asks for more")
    return steps[len(steps) - skip - last:len(steps) - skip]


def average(checkpoints: list[Path], dest: str | Path) -> Path:
    """Write the uniform average of the policy parameters of ``checkpoints`` (one run's, oldest first,
    e.g. ``tail(run, last)``: a weight average of a training tail, "SWA") as ``dest``'s checkpoint of
    the newest of them, with that checkpoint's metadata plus ``averaged_from`` (each one's update and
    parameter digest). No runner state: an average is for evaluation and shipping, not for resuming."""
    if not checkpoints:
        raise CheckpointError("no checkpoints to average")
    loaded = [load(c) for c in checkpoints]
    if len({jax.tree.structure(p.params) for p in loaded}) != 1 or len({p.policy for p in loaded}) != 1:
        raise CheckpointError(f"the checkpoints {[str(c) for c in checkpoints]} do not share one network; "
                              f"cannot average them")
    avg = jax.tree.map(lambda *xs: np.mean(np.stack([np.asarray(x, np.float64) for x in xs]), 0)
                       .astype(np.asarray(xs[0]).dtype), *[p.params for p in loaded])
    meta = dict(loaded[-1].meta)
    meta.pop("params_sha256", None)
    meta.pop("runner_sha256", None)
    meta["averaged_from"] = [{"checkpoint": str(c), "update": int(p.meta.get("update", -1)),
                              "params_sha256": p.meta.get("params_sha256")} for c, p in zip(checkpoints, loaded)]
    return save(dest, int(loaded[-1].meta.get("update", len(checkpoints))), avg, None, meta, keep=0)
