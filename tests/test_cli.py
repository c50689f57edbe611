"""The typed command lines (lstp_jax.cli.parse over one frozen dataclass per CLI): every field is
a flag with its docstring as help, and a command line tyro refuses is one 'error:' line naming the flag."""
from __future__ import annotations

import dataclasses
import importlib
import json
import re
import shlex
import sys
from pathlib import Path

import pytest

from lstp_jax.cli import parse

ROOT = Path(__file__).resolve().parents[1]

# command -> its config ("module:Class", or "path/to/script.py:Class" for a script outside a package)
COMMANDS = {
    "python -m lstp_jax.evaluate": "lstp_jax.evaluate:EvaluateConfig",
    "python -m lstp_jax.feasibility": "lstp_jax.feasibility:FeasibilityConfig",
    "python -m export": "export.__main__:ExportConfig",
    "python -m pybullet_check.eval": "pybullet_check.eval:PybulletEvalConfig",
    "python -m pybullet_check.fidelity": "pybullet_check.fidelity:FidelityConfig",
    "python -m pybullet_check.calibrate": "pybullet_check.calibrate:CalibrateConfig",
    "python -m pybullet_check.ros_bridge": "pybullet_check.ros_bridge:RosBridgeConfig",
    "python benchmarks/env_throughput.py": "benchmarks.env_throughput:EnvThroughputConfig",
    "python benchmarks/eval_throughput.py": "benchmarks.eval_throughput:EvalThroughputConfig",
    "python benchmarks/fidelity_gap.py": "benchmarks.fidelity_gap:FidelityGapConfig",
    "python benchmarks/pybullet_speed.py": "benchmarks.pybullet_speed:PybulletSpeedConfig",
    "python benchmarks/ros_latency.py": "benchmarks.ros_latency:RosLatencyConfig",
    "python benchmarks/runtime_hz.py": "benchmarks.runtime_hz:RuntimeHzConfig",
    "python benchmarks/train_throughput.py": "benchmarks.train_throughput:TrainThroughputConfig",
    "python benchmarks/minibatch_profile.py": "benchmarks.minibatch_profile:MinibatchProfileConfig",
    "python benchmarks/matmul_shapes.py": "benchmarks.matmul_shapes:MatmulShapesConfig",
    "python benchmarks/wrapper_throughput.py": "benchmarks.wrapper_throughput:WrapperThroughputConfig",
    "python scripts/ship_checkpoint.py": "scripts/ship_checkpoint.py:ShipConfig",
    "python scripts/plot_learning_curves.py": "scripts/plot_learning_curves.py:PlotCurvesConfig",
    "python scripts/average_checkpoints.py": "scripts/average_checkpoints.py:AverageConfig",
    "python scripts/passing_side.py": "scripts/passing_side.py:PassingSideConfig",
    "python scripts/ablation.py": "scripts/ablation.py:AblationConfig",
    "python scripts/trap_anatomy.py": "scripts/trap_anatomy.py:TrapAnatomyConfig",
    "python scripts/screen_tail.py": "scripts/screen_tail.py:ScreenConfig",
    "python scripts/frontier.py": "scripts/frontier.py:FrontierConfig",
    "python scripts/bottleneck_outcomes.py": "scripts/bottleneck_outcomes.py:BottleneckConfig",
    "python scripts/trap_escape_probe.py": "scripts/trap_escape_probe.py:ProbeConfig",
    "python scripts/branch_run.py": "scripts/branch_run.py:BranchConfig",
    "python scripts/finals_table.py": "scripts/finals_table.py:FinalsTableConfig",
}
CONFIGS = list(COMMANDS.values())
POSITIONAL = {"checkpoint", "policies", "run", "runs", "dest", "folders", "files"}  # fields given without a flag


def _config(name):
    mod, cls = name.split(":")
    try:
        if mod.endswith(".py"):  # a script: imported from its folder, as it runs
            sys.path.insert(0, str(ROOT / Path(mod).parent))
            try:
                return getattr(importlib.import_module(Path(mod).stem), cls)
            finally:
                sys.path.remove(str(ROOT / Path(mod).parent))
        return getattr(importlib.import_module(mod), cls)
    except ImportError as e:  # e.g. pybullet absent
        pytest.skip(f"{mod}: {e}")


def _documented_commands() -> tuple[list, list]:
    """Where the README, docs/ (text and JSON), notebooks/, scripts/, .ci and the packages' modules
    show a command of ``COMMANDS``: (command lines, mentions). A command line starts a line (a
    code block, a docstring's usage: ``(command, argv, where)``) and has no placeholders
    (``...``, ``[--flag]``, ``a|b``, ``{x}``, ``$VAR``, ``<x>``); a mention is any occurrence, as
    ``(command, flags, where)`` with the ``--flag`` names it uses."""
    files = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md")), *sorted((ROOT / "docs").rglob("*.json")),
             *sorted((ROOT / "notebooks").glob("*.py")), *sorted((ROOT / "scripts").glob("*.py")),
             *sorted((ROOT / ".ci").glob("*")),
             *sorted(f for f in ROOT.glob("*/*.py") if f.parent.name not in ("tests", "runs"))]
    texts = [(f, f.read_text()) for f in files if f.is_file()]
    for nb in sorted((ROOT / "notebooks").glob("*.ipynb")):
        cells = json.loads(nb.read_text()).get("cells", [])
        texts.append((nb, "\n".join("".join(c.get("source", [])) for c in cells)))
    names = "(" + "|".join(re.escape(c) for c in COMMANDS) + r")(?![\w./-])(.*)"
    line_pat = re.compile(r"^\s*(?:[$!]\s*)?(?:[A-Z_]+=\S*\s+)*" + names)  # after a prompt / env variables
    any_pat = re.compile(names)
    lines_out, mentions = [], []
    for f, text in texts:
        for i, line in enumerate(text.replace("\\\n", " ").splitlines()):
            where = f"{f.relative_to(ROOT)}:{i + 1}"
            for m in any_pat.finditer(line):
                rest = re.split(r"[`#\"')]|\s;|\s&&|\\n", m.group(2))[0]
                mentions.append((m.group(1), re.findall(r"(?<![\w-])--([a-z][\w.-]*)", rest), where))
            m = line_pat.match(line)
            if m:
                rest = re.split(r"[`#\"')]|\s;|\s&&", m.group(2))[0]
                if any(t in rest for t in ("...", "[", "|", "{", "$", "<")):
                    continue
                try:
                    lines_out.append((m.group(1), shlex.split(rest), where))
                except ValueError:
                    pass
    return lines_out, mentions


def test_every_documented_command_line_parses(capsys):
    """Each command line shown in the README, docs/, notebooks/, scripts/, .ci and the docstrings
    parses into its config, and every flag any of them mentions is a field of it (the flag names
    stayed when the command lines moved to typed configs)."""
    lines, mentions = _documented_commands()
    assert len({c for c, _, _ in lines}) >= 5 and len({c for c, _, _ in mentions}) >= 12  # the extraction works
    bad = []
    for cmd, argv, where in lines:
        try:
            cfg = _config(COMMANDS[cmd])
        except pytest.skip.Exception:
            continue
        try:
            parse(cfg, argv, prog=cmd)
        except SystemExit as e:
            if e.code not in (0, None):
                bad.append(f"{where}: {cmd} {shlex.join(argv)}: {capsys.readouterr().err.strip()}")
    for cmd, flags, where in mentions:
        try:
            cfg = _config(COMMANDS[cmd])
        except pytest.skip.Exception:
            continue
        known = {f.name.replace("_", "-") for f in dataclasses.fields(cfg)} | {"help"}
        bad += [f"{where}: {cmd} --{f}: no such flag" for f in flags if f not in known]
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("name", CONFIGS)
def test_help_lists_every_field_with_its_docstring(name, capsys):
    cfg = _config(name)
    assert dataclasses.is_dataclass(cfg) and cfg.__dataclass_params__.frozen
    with pytest.raises(SystemExit) as e:
        parse(cfg, ["--help"], prog="prog")
    assert e.value.code == 0
    out = " ".join(capsys.readouterr().out.replace("│", " ").split())
    for f in dataclasses.fields(cfg):
        if f.name not in POSITIONAL:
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


def test_use_compilation_cache_keeps_small_compiles_unless_the_environment_says_otherwise(monkeypatch, tmp_path):
    import jax
    from lstp_jax.cli import use_compilation_cache
    keys = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs")
    before = {k: getattr(jax.config, k) for k in keys}
    try:
        monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
        monkeypatch.delenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", raising=False)
        monkeypatch.setenv("HOME", str(tmp_path))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
        use_compilation_cache()
        assert jax.config.jax_compilation_cache_dir == str(tmp_path / ".cache" / "lstp_jax_jit")
        assert jax.config.jax_persistent_cache_min_compile_time_secs == 0.0
        # a folder or a threshold the user set is theirs
        monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "mine"))
        monkeypatch.setenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "2")
        jax.config.update("jax_compilation_cache_dir", str(tmp_path / "mine"))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 2.0)
        use_compilation_cache()
        assert jax.config.jax_compilation_cache_dir == str(tmp_path / "mine")
        assert jax.config.jax_persistent_cache_min_compile_time_secs == 2.0
    finally:
        for k, v in before.items():
            jax.config.update(k, v)
