"""Every notebook runs top to bottom on small artifacts that the test makes itself, and what it
computes (summaries, tables, evaluation outcomes, fidelity errors) equals the same numbers
computed here without the notebook."""
import csv
import json
import math
from pathlib import Path

import nbformat
import numpy as np
import pytest
from nbclient import NotebookClient

from lstp_jax import metrics
from lstp_jax.evaluate import evaluate_policy, main as evaluate_main
from lstp_jax.ppo import PPOConfig
from lstp_jax.protocols import PROTOCOLS
from lstp_jax.train import TrainConfig, train

NB = Path(__file__).resolve().parent.parent / "notebooks"
RESULT = "NB_RESULT "


@pytest.fixture(scope="module")
def artifacts(tmp_path_factory):
    d = tmp_path_factory.mktemp("nb")
    tiny = dict(preset="single-5", curriculum=False, net_hidden=8, num_envs=2, max_steps=30, total_steps=32,
                ppo=PPOConfig(rollout_len=8, minibatches=2, epochs=1), progress=False, tensorboard=False)
    a = train(TrainConfig(**tiny, out=str(d / "hs")))
    b = train(TrainConfig(**tiny, reward="conventional", out=str(d / "conv")))
    ev = d / "eval.json"
    assert evaluate_main([str(a), "--protocol", "table1", "--episodes", "3", "--max-steps", "40",
                          "--json", str(ev)]) in (0, None)
    return {"hs": a, "conv": b, "eval": ev, "dir": d}


def run_notebook(name: str, params: str, cwd: Path, result: str | None = None):
    """Run the notebook with its parameter cell replaced; with ``result`` (an expression over the
    notebook's variables), one more cell prints it as JSON, returned as the second value."""
    nb = nbformat.read(NB / f"{name}.ipynb", as_version=4)
    cells = [c for c in nb.cells if "parameters" in c.get("metadata", {}).get("tags", [])]
    assert len(cells) == 1, f"{name}: exactly one parameter cell"
    cells[0].source = params
    if result is not None:
        nb.cells.append(nbformat.v4.new_code_cell(f"import json as _json\nprint({RESULT!r} + _json.dumps({result}))"))
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(cwd)}}).execute()
    if result is None:
        return nb, None
    text = "".join(o.get("text", "") for o in nb.cells[-1].get("outputs", []))
    assert text.startswith(RESULT), f"{name}: no result printed ({text[:500]!r})"
    return nb, json.loads(text[len(RESULT):])


def outputs(nb) -> str:
    return "".join(o.get("text", "") + o.get("data", {}).get("text/plain", "")
                   for c in nb.cells for o in c.get("outputs", []))


def test_committed_notebooks_have_no_outputs():
    for p in sorted(NB.glob("*.ipynb")):
        nb = nbformat.read(p, as_version=4)
        for c in nb.cells:
            if c.cell_type == "code":
                assert not c.get("outputs") and c.get("execution_count") is None, p.name


def _tail_means(run: Path, smooth: int) -> dict:
    with open(run / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    return {k: float(np.mean([float(r[k]) for r in rows][-smooth:])) for k in ("SR", "CR", "return")}


def test_training_curves(artifacts):
    _, got = run_notebook(
        "training_curves", f"RUNS = {{'lstp': {str(artifacts['hs'])!r}, 'conv': {str(artifacts['conv'])!r}}}\n"
        f"HS_VS_CONVENTIONAL = ('lstp', 'conv')\nSMOOTH = 2\nOUT = {str(artifacts['dir'])!r}", artifacts["dir"],
        result="{'summary': summary, 'updates': {k: len(v['update']) for k, v in runs.items()}}")
    assert (artifacts["dir"] / "training_curves.png").is_file()
    for label, run in (("lstp", artifacts["hs"]), ("conv", artifacts["conv"])):
        want = _tail_means(run, 2)
        assert got["summary"][label] == pytest.approx(want, rel=1e-12, nan_ok=True), label
        with open(run / "metrics.csv") as f:
            assert got["updates"][label] == len(list(csv.DictReader(f))) >= 1


def test_results_tables(artifacts):
    nb, got = run_notebook("results_tables", f"EVAL_JSONS = [{str(artifacts['eval'])!r}]\nOUT = {str(artifacts['dir'])!r}",
                           artifacts["dir"], result="{'present': present, 'rows': len(rows)}")
    doc = json.loads(artifacts["eval"].read_text())
    assert got == {"present": ["table1"], "rows": len(doc["results"])}
    want = metrics.markdown_table(doc["results"], title=PROTOCOLS["table1"].title,
                                  references=metrics.REFERENCES["table1"])
    assert want in outputs(nb)  # the notebook's table is the one metrics makes of the JSON
    assert "LSTP-Net" in want and "(paper)" in want
    assert (artifacts["dir"] / "results.png").is_file()


def test_trajectories(artifacts):
    out = artifacts["dir"] / "traj.png"
    _, got = run_notebook(
        "trajectories", f"POLICIES = [{str(artifacts['hs'])!r}, {str(artifacts['conv'])!r}]\nPROTOCOL = 'table1'\n"
        f"SCENARIO = None\nEPISODES = 1\nMAX_STEPS = 20\nSEED = 0\nOUT = {str(out)!r}", artifacts["dir"],
        result="[{'policy': r['policy'], 'records': r['records'], 'steps': [t['steps'] for t in r['trajectories']]} "
               "for r in results]")
    assert out.is_file() and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(got) == 2
    want = evaluate_policy(str(artifacts["hs"]), "table1", episodes=1, seed=0, max_steps=20, trajectories=1)
    assert got[0]["policy"] == want["policy"]
    assert got[0]["records"] == want["records"]  # same outcomes and steps as evaluate_policy
    assert got[0]["steps"] == [t["steps"] for t in want["trajectories"]]


def test_sim_fidelity(artifacts):
    pytest.importorskip("pybullet")
    from pybullet_check.fidelity import run_fidelity
    out = artifacts["dir"] / "fid.png"
    _, got = run_notebook(
        "sim_fidelity", f"SECONDS = 1.0\nN_RANDOM = 1\nNOISE_SEEDS = 1\nSEED = 0\nFIDELITY_JSON = None\nOUT = {str(out)!r}",
        artifacts["dir"], result="{name: {g: s['mean_final_pos_err_m'] for g, s in m['summary'].items()} "
                                 "for name, m in res['models'].items()}")
    assert out.is_file()
    res = run_fidelity(seconds=1.0, n_random=1, seed=0, noise_seeds=1)
    want = {name: {g: s["mean_final_pos_err_m"] for g, s in m["summary"].items()} for name, m in res["models"].items()}
    assert got == want  # deterministic: PyBullet and the noise seeds are fixed
    assert set(got["default"]) == {"straight", "rotate", "random"}
    assert all(math.isfinite(v) and 0 <= v < 0.05 for v in got["default"].values())
