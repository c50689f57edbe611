"""Checkpoint integrity (issue 16): checksums recorded at save and checked at load and at resume,
non-finite parameters refused, checkpoints from before the checksums still load."""
from __future__ import annotations

import json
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
    meta = json.loads((ck / "meta.json").read_text())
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
    meta = json.loads((ck / "meta.json").read_text())
    del meta["params_sha256"]
    (ck / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(checkpoint.CheckpointError, match="non-finite"):
        checkpoint.load(ck)


def test_checkpoint_without_checksum_loads(tmp_path):
    ck = checkpoint.save(tmp_path / "run", 1, _params(), None, dict(META))
    meta = json.loads((ck / "meta.json").read_text())
    del meta["params_sha256"]
    (ck / "meta.json").write_text(json.dumps(meta))
    assert checkpoint.load(ck).policy == "linear"


def test_damaged_orbax_files_give_one_line_and_no_event_loop_tracebacks(tmp_path, monkeypatch, capsys):
    """A damaged OCDBT manifest: one short line naming the checkpoint; the 'Event loop is closed'
    tracebacks that tensorstore's late callbacks print afterwards (via sys.unraisablehook) are
    dropped, other unraisable errors are not."""
    import sys
    monkeypatch.setattr(sys, "unraisablehook", sys.__unraisablehook__)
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
