"""Checkpoint integrity (issue 16): checksums recorded at save and checked at load and at resume,
non-finite parameters refused, checkpoints from before the checksums still load."""
from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from lstp_jax import checkpoint
from lstp_jax.config import preset

META = {"policy": "linear", "env_config": preset("single-5").to_dict(), "net_kwargs": {}, "update": 1,
        "agent_steps": 16, "step": 16}


def _params(value=None):
    k = np.arange(64 * 48, dtype=np.float32).reshape(64, 48) / 1000.0
    if value is not None:
        k[3, 5] = value
    return {"params": {"dense_0": {"kernel": k, "bias": np.ones(48, np.float32)},
                       "log_std": np.full(2, -1.0, np.float32)}}


def _runner():
    return {"params": _params(), "step": np.array(7, np.int32), "obs": np.linspace(0, 1, 4096, dtype=np.float32)}


def flip_byte(folder: Path, at: float = 0.5) -> Path:
    """XOR one byte in the largest file under ``folder`` (the array data) at fraction ``at``."""
    f = max((p for p in folder.rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)
    b = bytearray(f.read_bytes())
    b[int(len(b) * at)] ^= 0x40
    f.write_bytes(bytes(b))
    return f


def test_checksums_recorded_and_a_flipped_byte_refused(tmp_path):
    ck = checkpoint.save(tmp_path / "run", 1, _params(), _runner(), dict(META))
    meta = json.loads(checkpoint.meta_file(ck).read_text())
    assert len(meta["params_sha256"]) == 64 and len(meta["runner_sha256"]) == 64
    assert meta["params_sha256"] == checkpoint.tree_sha256(_params())
    np.testing.assert_array_equal(checkpoint.load(ck).params["params"]["dense_0"]["kernel"],
                                  _params()["params"]["dense_0"]["kernel"])
    assert checkpoint.restore_runner(ck, _runner())["step"] == 7
    flip_byte(ck / "params")
    with pytest.raises(checkpoint.CheckpointError, match=r"params/ does not match the checksum") as e:
        checkpoint.load(tmp_path / "run")
    assert str(ck) in str(e.value) and "\n" not in str(e.value)
    flip_byte(ck / "runner")
    with pytest.raises(checkpoint.CheckpointError, match=r"runner/ does not match the checksum"):
        checkpoint.restore_runner(ck, _runner())


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_parameters_refused(tmp_path, bad):
    ck = checkpoint.save(tmp_path / "run", 1, _params(bad), None, dict(META))
    with pytest.raises(checkpoint.CheckpointError, match=r"parameter params/dense_0/kernel has 1 non-finite"):
        checkpoint.load(ck)
    # a checkpoint from before the checksums (no params_sha256): the finiteness check still applies
    meta = json.loads(checkpoint.meta_file(ck).read_text())
    del meta["params_sha256"]
    checkpoint.meta_file(ck).write_text(json.dumps(meta))
    with pytest.raises(checkpoint.CheckpointError, match="non-finite"):
        checkpoint.load(ck)


def test_checkpoint_without_checksum_loads(tmp_path):
    ck = checkpoint.save(tmp_path / "run", 1, _params(), None, dict(META))
    meta = json.loads(checkpoint.meta_file(ck).read_text())
    del meta["params_sha256"]
    checkpoint.meta_file(ck).write_text(json.dumps(meta))
    assert checkpoint.load(ck).policy == "linear"


def test_damaged_orbax_files_give_one_line_and_no_event_loop_tracebacks(tmp_path, monkeypatch, capsys):
    """A damaged OCDBT manifest: one short line naming the checkpoint; the 'Event loop is closed'
    tracebacks that tensorstore's late callbacks print afterwards (via sys.unraisablehook, or via
    PyErr_Print and so sys.excepthook from tensorstore's own threads: CI's failure of session 33) are
    dropped, other errors are not."""
    import ctypes
    import sys
    import threading
    monkeypatch.setattr(sys, "unraisablehook", sys.__unraisablehook__)
    monkeypatch.setattr(sys, "excepthook", sys.__excepthook__)
    ck = checkpoint.save(tmp_path / "run", 1, _params(), None, dict(META))
    man = ck / "params" / "manifest.ocdbt"
    b = bytearray(man.read_bytes())
    b[len(b) // 3:len(b) // 3 + 64] = bytes(64)
    man.write_bytes(bytes(b))
    with pytest.raises(checkpoint.CheckpointError, match="params do not load") as e:
        checkpoint.load(ck)
    assert "\n" not in str(e.value) and len(str(e.value)) < 500 and str(ck) in str(e.value)

    class Raises:  # its __del__ error reaches sys.unraisablehook, as tensorstore's late callbacks do
        def __init__(self, msg):
            self.msg = msg

        def __del__(self):
            raise RuntimeError(self.msg)

    capsys.readouterr()
    Raises("Event loop is closed")
    assert capsys.readouterr().err == ""
    Raises("something else")
    assert "something else" in capsys.readouterr().err

    def printed(msg):  # PyRun_SimpleString reports its exception through PyErr_Print, as those callbacks do
        t = threading.Thread(target=ctypes.pythonapi.PyRun_SimpleString, args=(f"raise RuntimeError({msg!r})".encode(),))
        t.start()
        t.join()
        return capsys.readouterr().err

    assert printed("Event loop is closed") == ""
    assert "RuntimeError: something else" in printed("something else")


def _names(run: Path) -> list[str]:
    return sorted(p.name for p in (run / "checkpoints").iterdir())


def _save_flat(ck: Path, params, runner, meta) -> Path:
    """A checkpoint in the flat layout that runs saved before the CheckpointManager hold (and the
    shipped checkpoints): params/ and runner/ as plain orbax checkpoints, meta.json beside them."""
    import orbax.checkpoint as ocp
    ck.mkdir(parents=True)
    with ocp.StandardCheckpointer() as c:
        c.save(ck.absolute() / "params", params)
        if runner is not None:
            c.save(ck.absolute() / "runner", runner)
    (ck / "meta.json").write_text(json.dumps({**meta, "params_sha256": checkpoint.tree_sha256(params)}))
    return ck


def test_manager_layout_retention_and_replacing_a_step(tmp_path):
    run = tmp_path / "run"
    ck = checkpoint.save(run, 1, _params(), _runner(), dict(META), keep=2)
    assert ck == run.absolute() / "checkpoints" / "step_000000001"
    assert {p.name for p in ck.iterdir()} >= {"params", "runner", "meta", "_CHECKPOINT_METADATA"}
    assert checkpoint.meta_file(ck) == ck / "meta" / "meta.json" and checkpoint.is_checkpoint(ck)
    assert checkpoint.read_meta(ck)["update"] == 1 and not checkpoint.is_checkpoint(run)
    for u in (2, 3, 4):
        checkpoint.save(run, u, _params(), _runner(), {**META, "update": u}, keep=2)
    assert _names(run) == ["step_000000003", "step_000000004"]
    assert checkpoint.latest(run) == run / "checkpoints" / "step_000000004"
    assert checkpoint.load(run).meta["update"] == 4
    # the same update again replaces it; an earlier update than the newest is saved too
    checkpoint.save(run, 4, _params(2.0), None, {**META, "update": 4}, keep=2)
    assert checkpoint.load(run).params["params"]["dense_0"]["kernel"][3, 5] == 2.0
    assert not (run / "checkpoints" / "step_000000004" / "runner").exists()
    checkpoint.save(run, 2, _params(), None, {**META, "update": 2}, keep=0)
    assert _names(run) == ["step_000000002", "step_000000003", "step_000000004"]
    # keep=0 keeps every checkpoint
    for u in (5, 6):
        checkpoint.save(run, u, _params(), None, {**META, "update": u}, keep=0)
    assert len(_names(run)) == 5


def test_partial_saves_are_never_latest_and_are_cleaned(tmp_path):
    run = tmp_path / "run"
    checkpoint.save(run, 1, _params(), None, dict(META))
    root = run / "checkpoints"
    orbax_tmp = root / "step_000000002.orbax-checkpoint-tmp-1700000000000000"  # a kill during a manager save
    (orbax_tmp / "params").mkdir(parents=True)
    (orbax_tmp / "meta").mkdir()
    dead = root / ".tmp-step_000000003-999999999"  # a kill during a save of the older code (no such pid)
    (dead / "params").mkdir(parents=True)
    live = root / f".tmp-step_000000003-{os.getppid()}"  # another process saving right now: left alone
    live.mkdir()
    (root / "step_000000009").mkdir()  # a step folder without metadata (damaged): passed over
    assert checkpoint.latest(run).name == "step_000000001"
    assert checkpoint.load(run).meta["update"] == 1
    assert checkpoint.clean_partial(run) == sorted([orbax_tmp.absolute(), dead.absolute()])
    assert _names(run) == [live.name, "step_000000001", "step_000000009"]
    assert checkpoint.clean_partial(run) == []
    assert checkpoint.clean_partial(tmp_path / "nowhere") == []
    orbax_tmp.mkdir()  # the manager also deletes orbax's partial folders itself before it saves
    checkpoint.save(run, 2, _params(), None, {**META, "update": 2})
    assert not orbax_tmp.exists() and checkpoint.latest(run).name == "step_000000002"


def test_a_save_that_dies_half_way_leaves_the_previous_checkpoint_latest(tmp_path, monkeypatch):
    """params/ written, then the save dies writing the metadata: nothing of step 2 is visible under
    its final name; latest and load give step 1; clean_partial removes the partial folder."""
    import orbax.checkpoint as ocp
    run = tmp_path / "run"
    checkpoint.save(run, 1, _params(), None, dict(META))

    async def dies(self, x, directory):
        raise RuntimeError("killed")

    monkeypatch.setattr(ocp.JsonCheckpointHandler, "_save_fn", dies)
    before = set(threading.enumerate())
    with pytest.raises(Exception):
        checkpoint.save(run, 2, _params(), _runner(), {**META, "update": 2})
    monkeypatch.undo()
    # the other items' writers were still running when the metadata raised: save joined them, so no
    # thread it started outlives it (they re-created the partial folder after a clean-up in CI before)
    # (asyncio's default-executor workers, "asyncio_N", idle until the interpreter exits; CI saw one)
    assert [t.name for t in threading.enumerate()
            if t not in before and not t.daemon and not t.name.startswith("asyncio_")] == []
    assert not (run / "checkpoints" / "step_000000002").exists()
    partial = [p for p in (run / "checkpoints").iterdir() if p.name.startswith("step_000000002.orbax-checkpoint-tmp")]
    assert len(partial) == 1 and any(p.name.startswith("params") for p in partial[0].iterdir())
    assert checkpoint.latest(run).name == "step_000000001" and checkpoint.load(run).meta["update"] == 1
    assert checkpoint.clean_partial(run) == [p.absolute() for p in partial]
    time.sleep(0.5)  # the clean-up is final: nothing writes there any more
    assert _names(run) == ["step_000000001"]
    assert not (run / "checkpoints" / "step_000000002").exists()


def test_runs_saved_before_the_manager_load_resume_and_go_on(tmp_path, caplog):
    """A run folder of flat step folders (the hand-written layout before orbax's CheckpointManager):
    its newest checkpoint loads and its runner restores; new saves go beside it in the manager's
    layout and retention drops the old steps in step order; orbax's warning about the flat folders'
    missing _CHECKPOINT_METADATA is not printed."""
    import logging
    caplog.set_level(logging.WARNING)
    run = tmp_path / "old"
    for u in (1, 2):
        _save_flat(run / "checkpoints" / f"step_{u:09d}", _params(float(u)), _runner(), {**META, "update": u})
    assert checkpoint.latest(run) == run / "checkpoints" / "step_000000002"
    assert checkpoint.meta_file(checkpoint.latest(run)).name == "meta.json"
    lp = checkpoint.load(run)
    assert lp.meta["update"] == 2 and lp.params["params"]["dense_0"]["kernel"][3, 5] == 2.0
    runner = checkpoint.restore_runner(checkpoint.latest(run), _runner())
    np.testing.assert_array_equal(runner["obs"], _runner()["obs"])
    checkpoint.save(run, 3, _params(3.0), _runner(), {**META, "update": 3}, keep=2)
    assert _names(run) == ["step_000000002", "step_000000003"]
    assert checkpoint.load(run).params["params"]["dense_0"]["kernel"][3, 5] == 3.0
    assert checkpoint.load(run / "checkpoints" / "step_000000002").meta["update"] == 2
    assert "_CHECKPOINT_METADATA" not in caplog.text
