"""``python -m pybullet_check.calibrate``: fit the surrogate's actuator and slip parameters to PyBullet.

::

    python -m pybullet_check.calibrate [--train 8] [--test 8] [--seconds 10] [--seed 0]
        [--out pybullet_check/calibrated.json] [--json REPORT] [--no-progress]

1. PyBullet rollouts (``pybullet_check.rollout.bullet_rollout``) of ``--train`` random
   piecewise-constant command sequences plus the straight (v = 1) and in-place rotation ones.
2. ``dynamics.wheel_accel_max`` is fitted by Nelder-Mead (``scipy.optimize.minimize``) on log(accel) to
   minimise the mean over sequences and time of |p_pb - p_sur| + 0.1 m/rad x |heading error|
   of the noise-free surrogate. A second fit adds a speed scale s (commands x s) to test whether
   the surrogate needs one; it is reported, and applied only if it lowers the test error (there
   is no such field in ``lstp_jax`` today, so it is recorded as ``speed_scale`` and
   ``calibrated_config`` refuses a value != 1 rather than ignore it).
3. Slip spread: one-step residuals of PyBullet against the fitted surrogate. Each control
   step's PyBullet motion is inverted into the arc's (v, w) and a sideways velocity (chord
   along the mid heading); the wheel rim speeds v -+ w L/2 against the surrogate's rate-limited
   wheel commands give the multiplicative slip e = realised / commanded - 1 (wheels commanded
   faster than 0.05 m/s). ``slip_std`` = std(e) and ``lateral_slip_std`` = std(sideways speed)
   over STEADY steps (no wheel rate-limited at this or the previous step); on ramping steps the
   residual is the deterministic within-step ramp of PyBullet's motor (the surrogate applies the
   rate-limited speed for the whole step), which ``wheel_accel_max`` absorbs -- both numbers are
   reported.
4. Before / after on ``--test`` held-out random sequences (another seed): mean position and
   heading error at 10 s for the SPEC defaults (noise off, and with noise: mean over seeds) and the
   calibrated preset.

The result is written as the named preset ``pybullet-calibrated`` to
``pybullet_check/calibrated.json``; ``calibrated_config(base)`` returns ``base`` with its
``dynamics`` fields replaced (every other group untouched).
"""
from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import math
import sys
import time
from pathlib import Path
from typing import Callable, Optional, Sequence

import numpy as np
from scipy.optimize import minimize

from lstp_jax.cli import parse
from lstp_jax.config import Config, preset

from .robot import RobotParams
from .rollout import (SequenceArgs, bullet_rollout, pose_errors, random_commands, rotate, straight, surrogate_batch,
                      surrogate_rollout, wrap)

CALIBRATION_FILE = Path(__file__).with_name("calibrated.json")
PRESET_NAME = "pybullet-calibrated"
HEADING_WEIGHT = 0.1  # m per rad in the fit's loss
CALIBRATED_FIELDS = ("wheel_accel_max", "slip_std", "slip_clip", "lateral_slip_std")


# ------------------------------------------------------------------------------------------
# the preset
# ------------------------------------------------------------------------------------------
def load_calibration(path: str | Path = CALIBRATION_FILE) -> dict:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no calibration at {str(path)!r}; run `python -m pybullet_check.calibrate` first")
    return json.loads(path.read_text())


def calibrated_config(base: Config, path: str | Path = CALIBRATION_FILE) -> Config:
    """``base`` with the PyBullet-calibrated ``dynamics`` fields (the named preset
    ``pybullet-calibrated``); every other group of ``base`` is kept."""
    d = load_calibration(path)
    dyn = {k: float(v) for k, v in d["dynamics"].items() if k in CALIBRATED_FIELDS}
    scale = float(d.get("speed_scale", 1.0))
    if abs(scale - 1.0) > 1e-12:
        raise ValueError(f"{path}: speed_scale = {scale} but lstp_jax has no speed-scale field; "
                         "add one (DynamicsConfig) before using this calibration")
    return dataclasses.replace(base, name=f"{base.name}+{d.get('name', PRESET_NAME)}",
                               dynamics=dataclasses.replace(base.dynamics, **dyn)).validate()


# ------------------------------------------------------------------------------------------
# the fit
# ------------------------------------------------------------------------------------------
def trajectory_loss(ref: np.ndarray, test: np.ndarray) -> float:
    pe, he = pose_errors(ref, test)
    return float(pe.mean() + HEADING_WEIGHT * np.abs(he).mean())


def nelder_mead(f: Callable[[np.ndarray], float], x0: Sequence[float], step: Sequence[float],
                max_iter: int = 200, xtol: float = 1e-5, ftol: float = 1e-9) -> tuple[np.ndarray, float, int]:
    """``scipy.optimize.minimize(method="Nelder-Mead")`` from the simplex x0, x0 + step_i e_i;
    returns (x, f(x), evaluations)."""
    x0 = np.asarray(x0, np.float64)
    simplex = np.vstack([x0, x0 + np.diag(np.asarray(step, np.float64))])
    r = minimize(f, x0, method="Nelder-Mead",
                 options={"initial_simplex": simplex, "maxiter": max_iter, "xatol": xtol, "fatol": ftol})
    return r.x, float(r.fun), int(r.nfev)


# ------------------------------------------------------------------------------------------
# slip spread
# ------------------------------------------------------------------------------------------
def step_motion(pose: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Invert each step's motion (T+1, 3) -> arc (v, w) (T,) each and sideways speed (T,)."""
    d = pose[1:, :2] - pose[:-1, :2]
    dth = wrap(pose[1:, 2] - pose[:-1, 2])
    mid = pose[:-1, 2] + dth / 2
    along = np.cos(mid) * d[:, 0] + np.sin(mid) * d[:, 1]
    side = -np.sin(mid) * d[:, 0] + np.cos(mid) * d[:, 1]
    half = dth / 2
    sinc = np.where(np.abs(half) < 1e-8, 1.0, np.sin(half) / np.where(np.abs(half) < 1e-8, 1.0, half))
    return along / (dt * sinc), dth / dt, side / dt


def slip_spread(bullet_poses: list[np.ndarray], wheels_cmd: np.ndarray, cmds: np.ndarray, cfg: Config,
                accel: float, min_speed: float = 0.05) -> dict:
    """Multiplicative wheel slip and sideways speed of PyBullet around the surrogate's wheels."""
    dt, sep = cfg.robot.dt, cfg.dynamics.wheel_separation
    e_all, e_steady, lat_all, lat_steady = [], [], [], []
    for k, pose in enumerate(bullet_poses):
        v, w, side = step_motion(pose, dt)
        real = np.stack([v - w * sep / 2, v + w * sep / 2], -1)
        wc = wheels_cmd[k]
        rb = cfg.robot
        c = np.stack([np.clip(cmds[k][:, 0], 0, rb.v_max), np.clip(cmds[k][:, 1], -rb.w_max, rb.w_max)], -1)
        target = np.stack([c[:, 0] - c[:, 1] * sep / 2, c[:, 0] + c[:, 1] * sep / 2], -1)
        limited = np.abs(target - wc) > 1e-6  # the rate limit was active at this step
        steady = ~(limited | np.concatenate([np.zeros((1, 2), bool), limited[:-1]], 0))
        moving = np.abs(wc) > min_speed
        e = real / np.where(moving, wc, 1.0) - 1.0
        e_all.append(e[moving])
        e_steady.append(e[moving & steady])
        lat_all.append(side)
        st = steady.all(-1)
        lat_steady.append(side[st])
    e_all, e_steady = np.concatenate(e_all), np.concatenate(e_steady)
    lat_all, lat_steady = np.concatenate(lat_all), np.concatenate(lat_steady)
    return {
        "steady": {"slip_mean": float(e_steady.mean()), "slip_std": float(e_steady.std()),
                   "slip_abs_max": float(np.abs(e_steady).max()), "lateral_std": float(lat_steady.std()),
                   "lateral_mean": float(lat_steady.mean()), "wheel_steps": int(e_steady.size)},
        "all": {"slip_mean": float(e_all.mean()), "slip_std": float(e_all.std()),
                "slip_abs_max": float(np.abs(e_all).max()), "lateral_std": float(lat_all.std()),
                "lateral_mean": float(lat_all.mean()), "wheel_steps": int(e_all.size)},
    }


# ------------------------------------------------------------------------------------------
# before / after
# ------------------------------------------------------------------------------------------
def test_errors(cmds: np.ndarray, bullet_poses: np.ndarray, cfg: Config, noise_seeds: int = 8) -> dict:
    """Mean final (and over-time) position / heading errors of ``cfg`` on test sequences; with the
    config's noise, averaged over ``noise_seeds``."""
    noisy = cfg.dynamics.slip_std > 0 or cfg.dynamics.lateral_slip_std > 0
    fin, mean_t, head = [], [], []
    for k in range(len(cmds)):
        s = surrogate_rollout(cmds[k], cfg, seeds=noise_seeds if noisy else 1, seed=1234 + k)
        pe, he = pose_errors(bullet_poses[k][None], s)
        fin.append(pe[:, -1].mean())
        mean_t.append(pe.mean())
        head.append(np.degrees(np.abs(he[:, -1])).mean())
    return {"mean_final_pos_err_m": float(np.mean(fin)), "max_final_pos_err_m": float(np.max(fin)),
            "mean_pos_err_m": float(np.mean(mean_t)), "mean_final_head_err_deg": float(np.mean(head)),
            "noise_seeds": noise_seeds if noisy else 1}


@dataclasses.dataclass(frozen=True)
class CalibrateConfig(SequenceArgs):
    """``python -m pybullet_check.calibrate``: every field is a flag (the defaults of ``calibrate`` too)."""

    train: int = 8
    """random training sequences (plus straight and rotation)"""
    test: int = 8
    """held-out random sequences"""
    out: Optional[str] = None
    """where the preset JSON goes (None: pybullet_check/calibrated.json, CALIBRATION_FILE)"""


_D = CalibrateConfig


def calibrate(n_train: int = _D.train, n_test: int = _D.test, seconds: float = _D.seconds, seed: int = _D.seed,
              base: Config | None = None, params: RobotParams = RobotParams(), progress: bool = False) -> dict:
    base = preset("single-5") if base is None else base
    dt = base.robot.dt
    rng_tr = np.random.default_rng([seed, 1])
    rng_te = np.random.default_rng([seed, 2])
    train = [straight(seconds, dt), rotate(seconds, dt)] + [random_commands(seconds, dt, rng_tr) for _ in range(n_train)]
    test = [random_commands(seconds, dt, rng_te) for _ in range(n_test)]
    t0 = time.time()
    seqs = train + test
    it = range(len(seqs))
    if progress:
        from tqdm.auto import tqdm
        it = tqdm(it, desc="PyBullet rollouts", unit="seq")
    bp = [None] * len(seqs)
    for i in it:
        bp[i] = bullet_rollout(seqs[i], base, params)["pose"]
    t_bullet = time.time() - t0
    tr_cmds, te_cmds = np.stack(train), np.stack(test)
    tr_pose, te_pose = np.stack(bp[: len(train)]), np.stack(bp[len(train):])

    def loss_accel(x):
        p, _ = surrogate_batch(tr_cmds, base, math.exp(x[0]))
        return trajectory_loss(tr_pose, p)

    def loss_accel_scale(x):
        p, _ = surrogate_batch(tr_cmds, base, math.exp(x[0]), x[1])
        return trajectory_loss(tr_pose, p)

    a0 = base.dynamics.wheel_accel_max
    t1 = time.time()
    x1, f1, n1 = nelder_mead(loss_accel, [math.log(a0)], [0.2])
    x2, f2, n2 = nelder_mead(loss_accel_scale, [x1[0], 1.0], [0.05, 0.01])
    accel = float(math.exp(x1[0]))
    accel2, scale2 = float(math.exp(x2[0])), float(x2[1])
    _, wheels_tr = surrogate_batch(tr_cmds, base, accel)
    spread = slip_spread(list(tr_pose), wheels_tr, list(tr_cmds), base, accel)
    t_fit = time.time() - t1

    # test errors of the speed-scale variant (reported only)
    p_s, _ = surrogate_batch(te_cmds, base, accel2, scale2)
    p_a, _ = surrogate_batch(te_cmds, base, accel)
    fin_scale = float(np.linalg.norm(p_s[:, -1, :2] - te_pose[:, -1, :2], axis=-1).mean())
    fin_accel = float(np.linalg.norm(p_a[:, -1, :2] - te_pose[:, -1, :2], axis=-1).mean())

    st = spread["steady"]
    slip_std = round(st["slip_std"], 5)
    lat_std = round(st["lateral_std"], 5)
    slip_clip = round(max(3 * slip_std, 1e-4), 5) if slip_std > 0 else base.dynamics.slip_clip
    cal_dyn = {"wheel_accel_max": round(accel, 4), "slip_std": slip_std, "slip_clip": min(slip_clip, 0.99),
               "lateral_slip_std": lat_std}
    doc = {
        "name": PRESET_NAME,
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "command": "python -m pybullet_check.calibrate",
        "dynamics": cal_dyn,
        "speed_scale": 1.0,
        "robot": params.to_dict(),
        "control_dt": dt,
        "fit": {
            "train_sequences": len(train), "test_sequences": len(test), "seconds": seconds, "seed": seed,
            "loss": f"mean |p_pb - p_sur| + {HEADING_WEIGHT} m/rad x mean |heading error| over time",
            "accel_only": {"wheel_accel_max": accel, "loss": f1, "evaluations": n1,
                           "test_mean_final_pos_err_m": fin_accel},
            "accel_and_speed_scale": {"wheel_accel_max": accel2, "speed_scale": scale2, "loss": f2,
                                      "evaluations": n2, "test_mean_final_pos_err_m": fin_scale,
                                      "applied": False},
            "slip_residuals": spread,
            "pybullet_wall_s": t_bullet, "fit_wall_s": t_fit,
        },
    }
    # before / after on the held-out sequences
    cal_cfg = dataclasses.replace(base, dynamics=dataclasses.replace(base.dynamics, **cal_dyn))
    doc["before"] = {"default": test_errors(te_cmds, te_pose, base.without_noise()),
                     "default+noise": test_errors(te_cmds, te_pose, base)}
    doc["after"] = {"calibrated": test_errors(te_cmds, te_pose, cal_cfg.without_noise()),
                    "calibrated+noise": test_errors(te_cmds, te_pose, cal_cfg)}
    return doc


def markdown(doc: dict) -> str:
    lines = ["| model | dynamics | mean final pos err (cm) | max final pos err (cm) | mean pos err over time (cm) | "
             "mean final heading err (deg) |", "|---|---|---|---|---|---|"]
    d0 = preset("single-5").dynamics
    dyn = {"default": f"accel {d0.wheel_accel_max}, slip {d0.slip_std} / lat {d0.lateral_slip_std}",
           "calibrated": (f"accel {doc['dynamics']['wheel_accel_max']:.3f}, slip {doc['dynamics']['slip_std']} / "
                          f"lat {doc['dynamics']['lateral_slip_std']}")}
    for phase in ("before", "after"):
        for name, e in doc[phase].items():
            noise = "noise off" if "noise" not in name else f"noise on, {e['noise_seeds']} seeds"
            lines.append(f"| {name} ({phase}) | {dyn[name.split('+')[0]]}; {noise} | {100 * e['mean_final_pos_err_m']:.2f} | "
                         f"{100 * e['max_final_pos_err_m']:.2f} | {100 * e['mean_pos_err_m']:.2f} | "
                         f"{e['mean_final_head_err_deg']:.2f} |")
    f = doc["fit"]
    sp = f["slip_residuals"]
    lines += ["", f"Held-out: {f['test_sequences']} random piecewise-constant sequences of {f['seconds']:g} s. "
                  f"Fit on {f['train_sequences']} (straight, rotation, random) by Nelder-Mead: "
                  f"wheel_accel_max = {f['accel_only']['wheel_accel_max']:.4f} m/s^2 "
                  f"({f['accel_only']['evaluations']} evaluations).",
              f"With a speed scale as well: accel {f['accel_and_speed_scale']['wheel_accel_max']:.4f}, "
              f"scale {f['accel_and_speed_scale']['speed_scale']:.5f} -> held-out mean final error "
              f"{100 * f['accel_and_speed_scale']['test_mean_final_pos_err_m']:.2f} cm vs "
              f"{100 * f['accel_only']['test_mean_final_pos_err_m']:.2f} cm without (not applied).",
              f"Slip residuals (one-step, PyBullet vs surrogate wheels): steady steps std "
              f"{sp['steady']['slip_std']:.5f} (mean {sp['steady']['slip_mean']:+.5f}), sideways std "
              f"{sp['steady']['lateral_std']:.5f} m/s; all steps incl. ramps std {sp['all']['slip_std']:.5f}, "
              f"sideways {sp['all']['lateral_std']:.5f} m/s."]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse(CalibrateConfig, argv, prog="python -m pybullet_check.calibrate", description=__doc__.split("\n\n")[0])
    if args.train < 0 or args.test < 1 or args.seconds <= 0:
        print("error: --train >= 0, --test >= 1 and --seconds > 0 are required", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out is not None else CALIBRATION_FILE
    for p in (out, Path(args.json) if args.json else None):
        if p is not None and not p.absolute().parent.is_dir():
            print(f"error: output folder of {str(p)!r} does not exist", file=sys.stderr)
            return 2
    doc = calibrate(args.train, args.test, args.seconds, args.seed, progress=not args.no_progress)
    print(markdown(doc))
    doc["command"] = " ".join(["python", "-m", "pybullet_check.calibrate"] + list(argv if argv is not None else sys.argv[1:]))
    out.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {out}", file=sys.stderr)
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
