"""Every notebook runs top to bottom on small artifacts that the test makes itself."""
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

from lstp_jax.evaluate import main as evaluate_main
from lstp_jax.ppo import PPOConfig
from lstp_jax.train import TrainConfig, train

NB = Path(__file__).resolve().parent.parent / "notebooks"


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


def run_notebook(name: str, params: str, cwd: Path) -> nbformat.NotebookNode:
    nb = nbformat.read(NB / f"{name}.ipynb", as_version=4)
    cells = [c for c in nb.cells if "parameters" in c.get("metadata", {}).get("tags", [])]
    assert len(cells) == 1, f"{name}: exactly one parameter cell"
    cells[0].source = params
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(cwd)}}).execute()
    return nb


def test_committed_notebooks_have_no_outputs():
    for p in sorted(NB.glob("*.ipynb")):
        nb = nbformat.read(p, as_version=4)
        for c in nb.cells:
            if c.cell_type == "code":
                assert not c.get("outputs") and c.get("execution_count") is None, p.name


def test_training_curves(artifacts):
    run_notebook("training_curves", f"RUNS = {{'lstp': {str(artifacts['hs'])!r}, 'conv': {str(artifacts['conv'])!r}}}\n"
                 f"HS_VS_CONVENTIONAL = ('lstp', 'conv')\nSMOOTH = 2\nOUT = {str(artifacts['dir'])!r}", artifacts["dir"])
    assert (artifacts["dir"] / "training_curves.png").is_file()


def test_results_tables(artifacts):
    nb = run_notebook("results_tables", f"EVAL_JSONS = [{str(artifacts['eval'])!r}]\nOUT = {str(artifacts['dir'])!r}",
                      artifacts["dir"])
    text = "".join(o.get("text", "") for c in nb.cells for o in c.get("outputs", []))
    assert "LSTP-Net" in text and "(paper)" in text
    assert (artifacts["dir"] / "results.png").is_file()


def test_trajectories(artifacts):
    out = artifacts["dir"] / "traj.png"
    run_notebook("trajectories", f"POLICIES = [{str(artifacts['hs'])!r}, {str(artifacts['conv'])!r}]\nPROTOCOL = 'table1'\nSCENARIO = None\n"
                 f"EPISODES = 1\nMAX_STEPS = 20\nSEED = 0\nOUT = {str(out)!r}", artifacts["dir"])
    assert out.is_file() and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_sim_fidelity(artifacts):
    out = artifacts["dir"] / "fid.png"
    run_notebook("sim_fidelity", f"SECONDS = 1.0\nN_RANDOM = 1\nNOISE_SEEDS = 1\nSEED = 0\nFIDELITY_JSON = None\nOUT = {str(out)!r}",
                 artifacts["dir"])
    assert out.is_file()
