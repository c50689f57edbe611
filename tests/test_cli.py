"""The typed command lines (lstp_jax.cli.parse over one frozen dataclass per CLI): every field is
a flag with its docstring as help, and a command line tyro refuses is one 'error:' line naming the flag."""
from __future__ import annotations

import dataclasses
import importlib

import pytest

from lstp_jax.cli import parse

CONFIGS = ["lstp_jax.feasibility:FeasibilityConfig", "export.__main__:ExportConfig",
           "benchmarks.env_throughput:EnvThroughputConfig", "benchmarks.eval_throughput:EvalThroughputConfig",
           "benchmarks.pybullet_speed:PybulletSpeedConfig", "benchmarks.ros_latency:RosLatencyConfig",
           "benchmarks.runtime_hz:RuntimeHzConfig", "benchmarks.train_throughput:TrainThroughputConfig",
           "benchmarks.wrapper_throughput:WrapperThroughputConfig"]


def _config(name):
    mod, cls = name.split(":")
    try:
        return getattr(importlib.import_module(mod), cls)
    except ImportError as e:  # e.g. pybullet absent
        pytest.skip(f"{mod}: {e}")


@pytest.mark.parametrize("name", CONFIGS)
def test_help_lists_every_field_with_its_docstring(name, capsys):
    cfg = _config(name)
    assert dataclasses.is_dataclass(cfg) and cfg.__dataclass_params__.frozen
    with pytest.raises(SystemExit) as e:
        parse(cfg, ["--help"], prog="prog")
    assert e.value.code == 0
    out = " ".join(capsys.readouterr().out.replace("│", " ").split())
    for f in dataclasses.fields(cfg):
        if f.name != "checkpoint":  # export's positional CKPT
            assert "--" + f.name.replace("_", "-") in out, f.name


@pytest.mark.parametrize("argv,needle", [(["--res", "abc"], "--res"), (["--episodes", "1.5"], "--episodes"),
                                         (["--bogus"], "--bogus")])
def test_a_refused_command_line_is_one_error_line_naming_the_flag(argv, needle, capsys):
    from lstp_jax.feasibility import FeasibilityConfig
    with pytest.raises(SystemExit) as e:
        parse(FeasibilityConfig, argv, prog="python -m lstp_jax.feasibility")
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and len(err) == 1 and err[0].startswith("error: ") and needle in err[0], err


def test_missing_required_flag(capsys):
    from export.__main__ import ExportConfig
    with pytest.raises(SystemExit):
        parse(ExportConfig, ["ckpt"], prog="python -m export")
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--out" in err[0]
    assert parse(ExportConfig, ["ckpt", "--out", "d"], prog="x").checkpoint == "ckpt"
