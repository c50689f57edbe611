"""Writes the analysis notebooks (outputs stripped) from the cell sources below.

    python notebooks/make_notebooks.py

Each notebook's first code cell is its parameter cell (tagged ``parameters``), so it runs
headless with papermill-style parameters or with nbclient after replacing that cell.
"""
from __future__ import annotations

from pathlib import Path

import nbformat as nbf

HERE = Path(__file__).parent


def notebook(title: str, intro: str, params: str, cells: list[str]) -> nbf.NotebookNode:
    nb = nbf.v4.new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nb.cells.append(nbf.v4.new_markdown_cell(f"# {title}\n\n{intro}"))
    p = nbf.v4.new_code_cell(params)
    p.metadata["tags"] = ["parameters"]
    nb.cells.append(p)
    for c in cells:
        if c.startswith("## "):
            nb.cells.append(nbf.v4.new_markdown_cell(c))
        else:
            nb.cells.append(nbf.v4.new_code_cell(c))
    return nb


TRAINING = notebook(
    "Training curves",
    "Reward, success/collision rates, entropy, KL and curriculum stage over agent-steps for one or "
    "several run folders (the `metrics.csv` that `python -m lstp_jax.train` writes), and the "
    "paper-style comparison of the HS and the conventional obstacle reward.",
    '# parameters: run folders to compare (label -> folder), and which two compare the rewards\n'
    'RUNS = {"lstp": "../checkpoints/lstp", "lstp-conventional": "../checkpoints/lstp-conventional"}\n'
    'HS_VS_CONVENTIONAL = ("lstp", "lstp-conventional")\n'
    'SMOOTH = 10  # updates in the moving average\n'
    'OUT = None  # folder to save the figures in, or None',
    [
        "import csv, math\nfrom pathlib import Path\nimport matplotlib\nmatplotlib.use('Agg')\n"
        "import matplotlib.pyplot as plt\nimport numpy as np\n\n"
        "def read_metrics(folder):\n"
        "    path = Path(folder) / 'metrics.csv'\n"
        "    if not path.is_file():\n"
        "        raise FileNotFoundError(f'{path} does not exist: is {folder!r} a run folder?')\n"
        "    with open(path) as f:\n"
        "        rows = list(csv.DictReader(f))\n"
        "    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]} if rows else {}\n\n"
        "def smooth(x, n):\n"
        "    n = max(1, min(n, len(x)))\n"
        "    return np.convolve(x, np.ones(n) / n, mode='valid') if len(x) else x\n\n"
        "runs = {label: read_metrics(folder) for label, folder in RUNS.items() if (Path(folder) / 'metrics.csv').is_file()}\n"
        "missing = sorted(set(RUNS) - set(runs))\n"
        "print('runs:', {k: len(v.get('update', [])) for k, v in runs.items()}, 'missing:', missing)",
        "## Curves",
        "keys = [('return', 'episode return'), ('SR', 'success rate (finished agent-episodes)'),\n"
        "        ('CR', 'collision rate'), ('entropy', 'policy entropy'), ('approx_kl', 'approx. KL'),\n"
        "        ('stage', 'curriculum stage'), ('explained_variance', 'explained variance'),\n"
        "        ('steps_per_s', 'agent-steps / s')]\n"
        "fig, axes = plt.subplots(2, 4, figsize=(16, 7))\n"
        "for ax, (k, title) in zip(axes.ravel(), keys):\n"
        "    for label, m in runs.items():\n"
        "        if k in m and len(m[k]):\n"
        "            y = m[k] if k == 'stage' else smooth(m[k], SMOOTH)\n"
        "            ax.plot(m['agent_steps'][len(m[k]) - len(y):], y, label=label)\n"
        "    ax.set_title(title); ax.set_xlabel('agent-steps')\n"
        "axes[0, 0].legend()\n"
        "fig.tight_layout()\n"
        "if OUT: Path(OUT).mkdir(parents=True, exist_ok=True); fig.savefig(Path(OUT) / 'training_curves.png', dpi=100)",
        "## HS vs conventional obstacle reward (paper §III-B)",
        "a, b = HS_VS_CONVENTIONAL\n"
        "fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))\n"
        "for ax, k in zip(axes, ('SR', 'CR')):\n"
        "    for label in (a, b):\n"
        "        if label in runs and len(runs[label].get(k, [])):\n"
        "            m = runs[label]; y = smooth(m[k], SMOOTH)\n"
        "            ax.plot(m['agent_steps'][len(m[k]) - len(y):], y, label=label)\n"
        "    ax.set_title(k); ax.set_xlabel('agent-steps'); ax.legend()\n"
        "fig.tight_layout()\n"
        "summary = {label: {k: float(np.mean(m[k][-SMOOTH:])) for k in ('SR', 'CR', 'return') if k in m and len(m[k])}\n"
        "           for label, m in runs.items()}\n"
        "summary",
    ])

RESULTS = notebook(
    "Results tables",
    "The evaluation JSONs that `python -m lstp_jax.evaluate ... --json OUT` writes, as the paper's "
    "tables (with 95 % Wilson intervals) and bar charts, beside the paper's numbers.",
    '# parameters: evaluation JSON files, one or more per protocol\n'
    'EVAL_JSONS = ["../docs/eval_table1.json", "../docs/eval_table2.json", "../docs/eval_table1_orig.json",\n'
    '              "../docs/eval_table2_orig.json"]\n'
    'OUT = None',
    [
        "import json\nfrom pathlib import Path\nimport matplotlib\nmatplotlib.use('Agg')\n"
        "import matplotlib.pyplot as plt\nimport numpy as np\n"
        "from lstp_jax import metrics\n\n"
        "def summaries(path):\n"
        "    d = json.loads(Path(path).read_text())\n"
        "    rows = d if isinstance(d, list) else d.get('policies', d.get('results', [d]))\n"
        "    return [r for r in rows if isinstance(r, dict) and 'SR' in r]\n\n"
        "rows = [r for p in EVAL_JSONS if Path(p).is_file() for r in summaries(p)]\n"
        "print(len(rows), 'policy rows from', [p for p in EVAL_JSONS if Path(p).is_file()])",
        "## Tables beside the paper (and, for the `-orig` worlds, the original code's result files)",
        "from lstp_jax.protocols import PROTOCOLS\n"
        "present = [p for p in PROTOCOLS if any(r.get('protocol') == p for r in rows)]\n"
        "for protocol in present:\n"
        "    ours = [r for r in rows if r.get('protocol') == protocol]\n"
        "    print(metrics.markdown_table(ours, title=PROTOCOLS[protocol].title, references=metrics.REFERENCES[protocol]))\n"
        "    print()",
        "## Bar charts",
        "fig, axes = plt.subplots(1, max(1, len(present)), figsize=(6 * max(1, len(present)), 4), squeeze=False)\n"
        "for ax, protocol in zip(axes[0], present):\n"
        "    ours = [r for r in rows if r.get('protocol') == protocol]\n"
        "    paper = metrics.PAPER_TABLES[protocol]\n"
        "    names = [f\"{r['policy']}\" for r in ours] + [f'paper {n}' for n in paper]\n"
        "    vals = np.array([[r['SR'], r['CR'], r['TR']] for r in ours]\n"
        "                    + [[p['SR'], p['CR'], p['TR']] for p in paper.values()], float)\n"
        "    x = np.arange(len(names))\n"
        "    for j, (k, c) in enumerate(zip(('SR', 'CR', 'TR'), ('tab:green', 'tab:red', 'tab:orange'))):\n"
        "        ax.bar(x + (j - 1) * 0.27, vals[:, j], 0.27, label=k, color=c)\n"
        "    ax.set_xticks(x, names, rotation=45, ha='right')\n"
        "    ax.set_title(protocol); ax.set_ylabel('%'); ax.legend()\n"
        "fig.tight_layout()\n"
        "if OUT: Path(OUT).mkdir(parents=True, exist_ok=True); fig.savefig(Path(OUT) / 'results.png', dpi=100)",
    ])


TRAJECTORIES = notebook(
    "Trajectories",
    "Fig. 5-style panels: a few evaluation episodes per policy (one colour per agent, goals marked, "
    "failed agents framed in red), run live through `lstp_jax.evaluate.evaluate_policy`.",
    '# parameters: policies (checkpoint folders or "orca"), protocol or scenario file, episodes\n'
    'POLICIES = ["orca", "../checkpoints/lstp"]\n'
    'PROTOCOL = "table2"\n'
    'SCENARIO = None  # a scenario JSON file instead of the protocol\'s random scenes\n'
    'EPISODES = 2\n'
    'MAX_STEPS = None  # shorten the episodes (None: the protocol\'s T_max)\n'
    'SEED = 0\n'
    'OUT = "trajectories.png"',
    [
        "from pathlib import Path\nimport matplotlib\nmatplotlib.use('Agg')\n"
        "from lstp_jax.evaluate import evaluate_policy\nfrom lstp_jax import viz\n\n"
        "results = []\n"
        "for p in POLICIES:\n"
        "    if p != 'orca' and not Path(p).exists():\n"
        "        print('skipping missing checkpoint', p); continue\n"
        "    results.append(evaluate_policy(p, PROTOCOL, episodes=EPISODES, seed=SEED, max_steps=MAX_STEPS,\n"
        "                                   scenario=SCENARIO, trajectories=EPISODES))\n"
        "[(r['policy'], r['SR'], r['CR'], r['TR']) for r in results]",
        "## Panels",
        "path = viz.plot_trajectories(results, OUT, title=f'{PROTOCOL}: {EPISODES} episodes')\n"
        "from IPython.display import Image\nImage(filename=str(path))",
    ])

FIDELITY = notebook(
    "Sim-to-sim fidelity",
    "The surrogate against PyBullet on identical open-loop command sequences (straight 1 m/s as in "
    "the paper's Fig. 3, in-place rotation, random piecewise-constant commands): position and "
    "heading error over time, for the default and the calibrated surrogate.",
    '# parameters\n'
    'SECONDS = 10.0\n'
    'N_RANDOM = 4\n'
    'NOISE_SEEDS = 4\n'
    'SEED = 0\n'
    'FIDELITY_JSON = None  # or a JSON written by `python -m pybullet_check.fidelity --json`, instead of running\n'
    'OUT = "fidelity.png"',
    [
        "import json\nfrom pathlib import Path\nimport matplotlib\nmatplotlib.use('Agg')\n"
        "import matplotlib.pyplot as plt\nimport numpy as np\n\n"
        "if FIDELITY_JSON:\n"
        "    res = json.loads(Path(FIDELITY_JSON).read_text())\n"
        "else:\n"
        "    from pybullet_check.fidelity import run_fidelity\n"
        "    res = run_fidelity(seconds=SECONDS, n_random=N_RANDOM, seed=SEED, noise_seeds=NOISE_SEEDS)\n"
        "list(res['models'])",
        "## Error over time",
        "fig, axes = plt.subplots(2, 3, figsize=(14, 6), sharex=True)\n"
        "for j, group in enumerate(('straight', 'rotate', 'random')):\n"
        "    for name, m in res['models'].items():\n"
        "        s = m['summary'].get(group)\n"
        "        if not s: continue\n"
        "        t = np.arange(1, len(s['curve_pos_err_m']) + 1) * res['dt']\n"
        "        axes[0, j].plot(t, 100 * np.asarray(s['curve_pos_err_m']), label=name)\n"
        "        axes[1, j].plot(t, s['curve_head_err_deg'], label=name)\n"
        "    axes[0, j].set_title(group); axes[0, j].set_ylabel('position error (cm)')\n"
        "    axes[1, j].set_ylabel('heading error (deg)'); axes[1, j].set_xlabel('s')\n"
        "axes[0, 0].legend()\nfig.tight_layout()\nfig.savefig(OUT, dpi=100)",
        "## Final errors",
        "{name: {g: round(100 * s['mean_final_pos_err_m'], 2) for g, s in m['summary'].items()}\n"
        " for name, m in res['models'].items()}  # cm",
    ])


def main() -> None:
    for name, nb in (("training_curves", TRAINING), ("results_tables", RESULTS),
                     ("trajectories", TRAJECTORIES), ("sim_fidelity", FIDELITY)):
        nbf.write(nb, HERE / f"{name}.ipynb")
        print("wrote", HERE / f"{name}.ipynb")


if __name__ == "__main__":
    main()
