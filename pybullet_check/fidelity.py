"""``python -m pybullet_check.fidelity``: the same open-loop commands in PyBullet and in the surrogate.

::

    python -m pybullet_check.fidelity [--seconds 10] [--random 8] [--seed 0] [--noise-seeds 8]
        [--out DIR] [--json OUT] [--no-calibrated]

Sequences (physical commands (v, w) at the control rate, 60 Hz):

(a) ``straight``: v = 1 m/s, w = 0 for 10 s (the paper's Fig. 3);
(b) ``rotate``: in-place rotation v = 0, w = pi rad/s;
(c) ``random``: piecewise-constant commands, each held for U(0.5, 2) s, v ~ U(0, 1) m/s,
    w ~ U(-pi, pi) rad/s (``--random`` sequences).

PyBullet: one robot of ``pybullet_check.robot`` on an empty floor (``BulletWorld``), from the
origin with heading 0. Surrogate: exactly ``lstp_jax.dynamics.drive`` (actuator rate limit +
slip) and ``lstp_jax.dynamics.arc_pose`` (exact arc) per step -- what ``NavEnv.step_command``
does away from obstacles (``tests/test_pybullet.py`` checks the two agree) -- for each model:

* ``default``: the SPEC defaults with the noise off (the surrogate's mean behaviour);
* ``default+noise``: the SPEC defaults with slip noise, mean error over ``--noise-seeds`` seeds;
* ``calibrated`` (and ``calibrated+noise``): ``pybullet_check.calibrate.calibrated_config`` when
  ``pybullet_check/calibrated.json`` exists.

Errors are PyBullet minus surrogate: position error |p_pb - p_sur| (m) and heading error
(wrapped, degrees) at 1, 2, 5 and 10 s; printed as a markdown table, drawn to
``DIR/fidelity.png``; ``--json`` writes every number and the error curves.
"""
from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from lstp_jax.cli import parse, write_json
from lstp_jax.config import Config, preset

from .calibrate import CALIBRATION_FILE, calibrated_config
from .robot import RobotParams
from .rollout import SequenceArgs, bullet_rollout, pose_errors, standard_sequences, surrogate_rollout

REPORT_TIMES = (1.0, 2.0, 5.0, 10.0)


# ------------------------------------------------------------------------------------------
# the report
# ------------------------------------------------------------------------------------------
def models(base: Config, use_calibrated: bool = True) -> dict[str, tuple[Config, bool]]:
    """name -> (config, noisy)."""
    out = {"default": (base.without_noise(), False), "default+noise": (base, True)}
    if use_calibrated:
        if CALIBRATION_FILE.is_file():
            cal = calibrated_config(base)
            out["calibrated"] = (cal.without_noise(), False)
            if cal.dynamics.slip_std > 0 or cal.dynamics.lateral_slip_std > 0:
                out["calibrated+noise"] = (cal, True)
    return out


@dataclasses.dataclass(frozen=True)
class FidelityConfig(SequenceArgs):
    """``python -m pybullet_check.fidelity``: every field is a flag (the defaults of ``run_fidelity`` too)."""

    random: int = 8
    """random piecewise-constant sequences"""
    noise_seeds: int = 8
    """slip-noise seeds of the '+noise' models"""
    out: Optional[str] = None
    """folder for fidelity.png (and fidelity.md)"""
    no_calibrated: bool = False
    """skip the calibrated preset"""


_D = FidelityConfig


def run_fidelity(seconds: float = _D.seconds, n_random: int = _D.random, seed: int = _D.seed,
                 noise_seeds: int = _D.noise_seeds,
                 base: Config | None = None, params: RobotParams = RobotParams(), use_calibrated: bool = True,
                 progress: bool = False, sequences: dict[str, np.ndarray] | None = None) -> dict:
    base = preset("single-5") if base is None else base
    dt = base.robot.dt
    seqs = standard_sequences(seconds, dt, n_random, seed) if sequences is None else sequences
    mdl = models(base, use_calibrated)
    t0 = time.time()
    bullet = {}
    it = seqs.items()
    if progress:
        from tqdm.auto import tqdm
        it = tqdm(list(it), desc="PyBullet rollouts", unit="seq")
    for k, c in it:
        bullet[k] = bullet_rollout(c, base, params)
    t_bullet = time.time() - t0
    res: dict = {"seconds": seconds, "dt": dt, "sequences": list(seqs), "models": {}, "report_times": [],
                 "robot": params.to_dict(), "pybullet_wall_s": t_bullet}
    times = [t for t in REPORT_TIMES if t <= seconds + 1e-9] or [seconds]
    res["report_times"] = times
    idx = [int(round(t / dt)) for t in times]
    for name, (cfg, noisy) in mdl.items():
        per = {}
        for k, c in seqs.items():
            s = surrogate_rollout(c, cfg, seeds=noise_seeds if noisy else 1, seed=seed + 1)
            pe, he = pose_errors(bullet[k]["pose"][None], s)
            pe_m, he_m = pe.mean(0), np.abs(he).mean(0)  # mean over noise seeds
            per[k] = {"pos_err": pe_m, "head_err": he_m, "final_pos": s[:, -1].mean(0).tolist()}
        rand = [k for k in seqs if k.startswith("random")]
        summary = {}
        for group, keys in (("straight", ["straight"]), ("rotate", ["rotate"]), ("random", rand)):
            keys = [k for k in keys if k in per]
            if not keys:
                continue
            pe = np.stack([per[k]["pos_err"] for k in keys])
            he = np.stack([per[k]["head_err"] for k in keys])
            summary[group] = {
                "pos_err_m": [float(pe[:, i].mean()) for i in idx],
                "pos_err_max_m": [float(pe[:, i].max()) for i in idx],
                "head_err_deg": [float(np.degrees(he[:, i].mean())) for i in idx],
                "mean_final_pos_err_m": float(pe[:, -1].mean()),
                "curve_pos_err_m": pe.mean(0).tolist(),
                "curve_head_err_deg": np.degrees(he.mean(0)).tolist(),
            }
        res["models"][name] = {"dynamics": dataclasses.asdict(cfg.dynamics), "noisy": noisy,
                               "noise_seeds": noise_seeds if noisy else 1, "summary": summary,
                               "per_sequence_final_pos_err_m": {k: float(v["pos_err"][-1]) for k, v in per.items()}}
    res["_bullet"] = bullet
    res["_seqs"] = seqs
    res["_configs"] = {name: cfg for name, (cfg, _) in mdl.items()}
    return res


def markdown(res: dict) -> str:
    times = res["report_times"]
    head = "| model | sequence | " + " | ".join(f"pos err @{t:g} s (cm)" for t in times) + " | " + \
        " | ".join(f"heading err @{t:g} s (deg)" for t in times) + " |"
    lines = [head, "|" + "---|" * (2 + 2 * len(times))]
    for name, m in res["models"].items():
        for group, s in m["summary"].items():
            n_random = len([k for k in res["sequences"] if k.startswith("random")])
            label = group if group != "random" else f"random (mean of {n_random})"
            lines.append(f"| {name} | {label} | " + " | ".join(f"{100 * v:.2f}" for v in s["pos_err_m"]) + " | " +
                         " | ".join(f"{v:.2f}" for v in s["head_err_deg"]) + " |")
    lines.append("")
    lines.append("Errors: PyBullet minus surrogate, same commands, same start; '+noise' rows are the mean over "
                 "slip-noise seeds.")
    return "\n".join(lines)


def plot(res: dict, path: str | Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    dt = res["dt"]
    fig, axes = plt.subplots(1, 4, figsize=(18, 4.2))
    names = list(res["models"])
    colors = {n: c for n, c in zip(names, ["tab:blue", "tab:cyan", "tab:red", "tab:orange"])}
    bul = res["_bullet"]
    # (1) xy of two random sequences
    ax = axes[0]
    shown = [k for k in res["sequences"] if k.startswith("random")][:2]
    for k in shown:
        p = bul[k]["pose"]
        ax.plot(p[:, 0], p[:, 1], "k-", lw=2, label="PyBullet" if k == shown[0] else None)
        for n in names:
            if "noise" in n:
                continue
            s = surrogate_rollout(res["_seqs"][k], res["_configs"][n])[0]
            ax.plot(s[:, 0], s[:, 1], "--", color=colors[n], lw=1.2, label=f"surrogate {n}" if k == shown[0] else None)
    ax.set_aspect("equal")
    ax.set_title("random commands: paths (10 s)")
    ax.legend(fontsize=7)
    for ax, group, key, ylabel in ((axes[1], "straight", "curve_pos_err_m", "position error (cm)"),
                                   (axes[2], "random", "curve_pos_err_m", "position error (cm)"),
                                   (axes[3], "random", "curve_head_err_deg", "heading error (deg)")):
        for n in names:
            s = res["models"][n]["summary"].get(group)
            if s is None:
                continue
            y = np.asarray(s[key]) * (100 if key == "curve_pos_err_m" else 1)
            ax.plot(np.arange(len(y)) * dt, y, color=colors[n], label=n)
        ax.set_xlabel("time (s)")
        ax.set_ylabel(ylabel)
        ax.set_title(f"{group}: {ylabel.split(' (')[0]}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("PyBullet vs surrogate, identical open-loop commands")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _public(res: dict) -> dict:
    return {k: v for k, v in res.items() if not k.startswith("_")}


def main(argv: Sequence[str] | None = None) -> int:
    args = parse(FidelityConfig, argv, prog="python -m pybullet_check.fidelity", description=__doc__.split("\n\n")[0])
    if args.seconds <= 0 or args.random < 0 or args.noise_seeds < 1:
        print("error: --seconds must be > 0, --random >= 0, --noise-seeds >= 1", file=sys.stderr)
        return 2
    for p in (args.json,):
        if p and not Path(p).absolute().parent.is_dir():
            print(f"error: output folder of {p!r} does not exist", file=sys.stderr)
            return 2
    res = run_fidelity(args.seconds, args.random, args.seed, args.noise_seeds,
                       use_calibrated=not args.no_calibrated, progress=not args.no_progress)
    md = markdown(res)
    print(md)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        plot(res, out / "fidelity.png")
        (out / "fidelity.md").write_text(md + "\n")
        print(f"wrote {out / 'fidelity.png'}", file=sys.stderr)
    if args.json:
        write_json(args.json, _public(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
