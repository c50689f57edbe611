"""One-change experiments on the sim-to-sim gap: the same agent-trials in the surrogate and in
PyBullet, once per named variant that changes ONE thing in one simulator (or in the shared
evaluation config), against the harness as it is.

    python benchmarks/fidelity_gap.py [--checkpoint checkpoints/lstp] [--protocol table2-orig] [--episodes 20]
        [--seed 0] [--variants all|NAME,NAME,...] [--max-steps N] [--json OUT] [--no-progress] [--surrogate-only]

Every variant runs the same scenes (episodes 0..N-1 of ``--seed``, those of ``lstp_jax.evaluate``)
with the same LiDAR-noise streams; a simulator whose inputs a variant does not change is not
re-run (its results are shared with the baseline). Per variant it prints SR in both simulators,
the gap (PyBullet - surrogate, points), the paired outcome agreement and the collision kinds
(robot / obstacle / wall) in each, and ``--json`` writes the comparison per variant with the
per-trial records (outcome, steps, what each collision hit).

Variants (``VARIANTS``; ``--variants`` picks some, comma-separated):

* ``baseline``: the harness as documented (docs/fidelity.md).
* ``surrogate-calibrated``: the surrogate with ``pybullet_check/calibrated.json`` dynamics.
* ``surrogate-no-slip``: the surrogate's slip noise off (PyBullet has none).
* ``pybullet-clearance-only``: PyBullet's collision = clearance < 1 cm only (the surrogate's
  criterion; no contact points).
* ``pybullet-contact-only``: PyBullet's collision = a penetrating contact point only.
* ``collision-distance-0``: both simulators' clearance criterion at 0 m instead of 0.01 m.
* ``pybullet-scan-delay``: PyBullet's frame pushed at a step is the scan of the step before
  (a one-step LiDAR latency; the surrogate scans at the end of the step).
* ``pybullet-480hz``: PyBullet physics at 480 Hz (default 240 Hz).
* ``pybullet-section-0.10``: the other robots' cross-section at the LiDAR plane a 0.10 m
  turret instead of the 0.18 m disk (``RobotParams.lidar_section_radius``; bodies still collide
  at 0.18 m).
* ``surrogate-reseeded`` / ``pybullet-reseeded``: the same scenes under another noise stream
  (the surrogate's slip and LiDAR noise; PyBullet's LiDAR noise): how far a simulator agrees with
  itself. Where robots meet, small differences grow, so this is the floor of the paired
  agreement that any two simulators can reach; the last column gives every variant's agreement
  with the first variant run (``baseline`` unless ``--variants`` says otherwise), per simulator.

``--surrogate-only`` runs no PyBullet at all: only variants that change the surrogate (or nothing)
are allowed, and the table's PyBullet columns are empty. With ``--variants baseline,surrogate-reseeded``
it measures the surrogate's self-agreement at 1000 agent-trials in a minute or two, the chaos bound
of the paired agreement (docs/fidelity.md).

This is a benchmark command, not a test: one table2-orig episode (10 agent-trials) takes ~25 s
per PyBullet variant on the shared 2-core machine (measured under load; the issue's 200+
agent-trials: ~10 min per PyBullet variant, 8 of the 11 variants re-run PyBullet). ``--episodes 2``
checks that it runs.
"""
from __future__ import annotations

import dataclasses
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lstp_jax.cli import code_version, parse, write_json  # noqa: E402
from lstp_jax.config import Config, preset  # noqa: E402
from lstp_jax import metrics  # noqa: E402
from lstp_jax.metrics import HIT_KIND_NAMES  # noqa: E402
from lstp_jax.protocols import PROTOCOLS, eval_config, get_protocol  # noqa: E402
from pybullet_check import eval as pe  # noqa: E402
from pybullet_check.robot import RobotParams  # noqa: E402


@dataclass(frozen=True)
class Variant:
    """One change: ``surrogate`` maps the policy's config to the surrogate's (and, with
    ``shared``, PyBullet's too); ``bullet`` are ``run_bullet_episode`` options; ``robot`` the
    PyBullet robot's parameters."""

    name: str
    change: str
    surrogate: Optional[str] = None  # a key of _CONFIG_CHANGES
    shared: bool = False  # the config change applies to PyBullet's config as well
    bullet: tuple = ()  # (key, value) pairs of run_bullet_episode options
    robot: RobotParams = field(default_factory=RobotParams)
    noise_offset: int = 0  # the surrogate's noise streams: those of seed + noise_offset (same scenes)
    bullet_noise_offset: int = 0  # PyBullet's LiDAR-noise stream: that of seed + bullet_noise_offset


def _no_slip(cfg: Config) -> Config:
    return cfg.override(dynamics={"slip_std": 0.0, "lateral_slip_std": 0.0})


def _calibrated(cfg: Config) -> Config:
    from pybullet_check.calibrate import calibrated_config
    return calibrated_config(cfg)


def _collision_distance_0(cfg: Config) -> Config:
    return cfg.override(reward={"collision_distance": 0.0})


_CONFIG_CHANGES = {"calibrated": _calibrated, "no-slip": _no_slip, "collision-distance-0": _collision_distance_0}

VARIANTS = (
    Variant("baseline", "none (the harness as documented)"),
    Variant("surrogate-calibrated", "surrogate dynamics: pybullet_check/calibrated.json", surrogate="calibrated"),
    Variant("surrogate-no-slip", "surrogate slip noise off", surrogate="no-slip"),
    Variant("pybullet-clearance-only", "PyBullet collision: clearance < 1 cm only", bullet=(("criterion", "clearance"),)),
    Variant("pybullet-contact-only", "PyBullet collision: contact points only", bullet=(("criterion", "contact"),)),
    Variant("collision-distance-0", "both: clearance criterion 0 m (was 0.01 m)", surrogate="collision-distance-0",
            shared=True),
    Variant("pybullet-scan-delay", "PyBullet LiDAR one control step late", bullet=(("scan_delay", 1),)),
    Variant("pybullet-480hz", "PyBullet physics 480 Hz (was 240 Hz)",
            bullet=(("world_kwargs", (("physics_hz", 480.0),)),)),
    Variant("pybullet-section-0.10", "PyBullet robots 0.10 m wide at the LiDAR plane (was 0.18 m)",
            robot=RobotParams(lidar_section_radius=0.10)),
    Variant("surrogate-reseeded", "surrogate slip / LiDAR noise from another stream (seed + 1000), same scenes",
            noise_offset=1000),
    Variant("pybullet-reseeded", "PyBullet LiDAR noise from another stream (seed + 1000), same scenes",
            bullet_noise_offset=1000),
)
VARIANT_NAMES = tuple(v.name for v in VARIANTS)


def _bullet_kwargs(v: Variant) -> dict:
    kw = dict(v.bullet)
    if "world_kwargs" in kw:
        kw["world_kwargs"] = dict(kw["world_kwargs"])
    return kw


def changes_pybullet(v: Variant) -> bool:
    """Whether ``v`` changes anything PyBullet runs (its options, robot, noise stream or config)."""
    return bool(v.bullet) or v.robot != RobotParams() or v.bullet_noise_offset != 0 or v.shared


def _kinds(counts: dict) -> str:
    """Collision counts by what was hit, as 'robot/obstacle/wall'."""
    return "/".join(str(counts[k]) for k in HIT_KIND_NAMES)


def run(checkpoint: str, protocol: str, episodes: int, seed: int = 0, variants=VARIANT_NAMES,
        max_steps: int | None = None, progress: bool = True, workers: int = 1, surrogate_only: bool = False) -> dict:
    """Every variant of ``variants`` on the same ``episodes`` scenes; returns the JSON document.
    ``workers``: PyBullet episodes in that many processes (``pybullet_check.eval.bullet_results``).
    ``surrogate_only``: no PyBullet run; a variant that changes PyBullet is refused (EvalError)."""
    by_name = {v.name: v for v in VARIANTS}
    if surrogate_only and any(changes_pybullet(by_name[n]) for n in variants):
        raise pe.EvalError("--surrogate-only allows only variants that leave PyBullet alone: "
                         + ", ".join(v.name for v in VARIANTS if not changes_pybullet(v)))
    policy = pe.load_policy(checkpoint)
    base_cfg = policy.config if policy.config is not None else preset(get_protocol(protocol).preset)
    sur_cache: dict = {}
    bul_cache: dict = {}
    rows, out = [], []
    base = None
    for name in variants:
        v = by_name[name]
        t0 = time.time()
        sur_cfg = _CONFIG_CHANGES[v.surrogate](base_cfg) if v.surrogate else base_cfg
        bul_base = sur_cfg if v.shared else base_cfg
        sur_policy = dataclasses.replace(policy, config=sur_cfg)
        skey = (sur_cfg, v.noise_offset)
        if skey not in sur_cache:
            sur_cache[skey] = pe.surrogate_results(sur_policy, protocol, episodes, seed, None, max_steps, progress,
                                                   noise_seed=seed + v.noise_offset if v.noise_offset else None)
        sur = sur_cache[skey]
        cfg = eval_config(protocol, bul_base, max_steps)
        kw = _bullet_kwargs(v)
        bkey = (cfg, v.bullet, v.robot, v.bullet_noise_offset)
        if bkey not in bul_cache and not surrogate_only:
            bul_cache[bkey] = _bullet_results(policy if not v.shared else sur_policy, cfg, episodes, seed, v.robot, kw,
                                              progress, name, v.bullet_noise_offset, workers)
        bul = bul_cache.get(bkey)  # None with surrogate_only
        if base is None:  # the first variant run is the reference of the self-agreement columns
            base = (sur, bul)
        self_sur = 100 * pe.compare(base[0], sur)["agreement"]
        if bul is None:
            recs, summary = pe.records_with_hits(sur), pe.summarize(sur)
            ks = metrics.collision_kinds(recs)
            rows.append({"variant": name, "SR_surrogate": summary["SR"], "SR_pybullet": math.nan,
                         "gap": math.nan, "agreement": math.nan, "kinds_surrogate": _kinds(ks), "kinds_pybullet": "–",
                         "self_surrogate": self_sur, "self_pybullet": math.nan})
            out.append({"variant": name, "change": v.change, "surrogate": summary,
                        "collision_kinds": {"surrogate": ks}, "wall_s": time.time() - t0,
                        "agreement_with_first_variant": {"surrogate": self_sur / 100},
                        "noise_offset": {"surrogate": v.noise_offset},
                        "surrogate_dynamics_config": dataclasses.asdict(sur_cfg.dynamics),
                        "collision_distance": {"surrogate": sur_cfg.reward.collision_distance},
                        "records": [{"episode": rs["episode"], "agent": rs["agent"], "surrogate": rs["outcome"],
                                     "surrogate_steps": rs["steps"], "surrogate_hit": rs["hit"]}
                                    for rs in recs]})
            if progress:
                print(f"{name}: SR {rows[-1]['SR_surrogate']:.1f} (surrogate), agreement with the first variant "
                      f"{self_sur:.1f} %", file=sys.stderr)
            continue
        cmp = pe.compare(sur, bul)
        self_bul = 100 * pe.compare(base[1], bul)["agreement"]
        ck = cmp["collision_kinds"]
        rows.append({"variant": name, "SR_surrogate": cmp["surrogate"]["SR"], "SR_pybullet": cmp["pybullet"]["SR"],
                     "gap": cmp["gap"]["SR"], "agreement": 100 * cmp["agreement"],
                     "kinds_surrogate": _kinds(ck["surrogate"]), "kinds_pybullet": _kinds(ck["pybullet"]),
                     "self_surrogate": self_sur, "self_pybullet": self_bul})
        out.append({"variant": name, "change": v.change, **cmp, "wall_s": time.time() - t0,
                    "agreement_with_first_variant": {"surrogate": self_sur / 100, "pybullet": self_bul / 100},
                    "noise_offset": {"surrogate": v.noise_offset, "pybullet": v.bullet_noise_offset},
                    "bullet_options": kw, "robot": v.robot.to_dict(),
                    "surrogate_dynamics_config": dataclasses.asdict(sur_cfg.dynamics),
                    "collision_distance": {"surrogate": sur_cfg.reward.collision_distance,
                                           "pybullet": cfg.reward.collision_distance},
                    "records": [{"episode": rs["episode"], "agent": rs["agent"],
                                 "surrogate": rs["outcome"], "surrogate_steps": rs["steps"], "surrogate_hit": rs["hit"],
                                 "pybullet": rb["outcome"], "pybullet_steps": rb["steps"], "pybullet_hit": rb["hit"]}
                                for rs, rb in zip(pe.records_with_hits(sur), pe.records_with_hits(bul))]})
        if progress:
            print(f"{name}: SR {rows[-1]['SR_surrogate']:.1f} / {rows[-1]['SR_pybullet']:.1f}, "
                  f"agreement {rows[-1]['agreement']:.1f} %", file=sys.stderr)
    a = eval_config(protocol, base_cfg).world.num_agents
    return {"checkpoint": checkpoint, "policy": policy.label, "protocol": protocol, "episodes": episodes,
            "agent_trials": episodes * a, "seed": seed, "max_steps": max_steps, "surrogate_only": surrogate_only,
            "rows": rows, "variants": out,
            "code_version": code_version(("lstp_jax", "pybullet_check"), per_file=True)}


def _bullet_results(policy, cfg: Config, episodes: int, seed: int, robot: RobotParams, kw: dict, progress: bool,
                    name: str, noise_offset: int = 0, workers: int = 1) -> dict:
    scenes = pe.episode_scenes(cfg, seed, episodes, None)
    done = []

    def tick(e: int, r: dict) -> None:
        done.append(e)
        if progress:
            print(f"  {name}: PyBullet episode {len(done)}/{episodes}", file=sys.stderr)

    return pe.bullet_results(policy, cfg, scenes, seed, robot, kw, workers, noise_offset, on_episode=tick)


def _pct(x: float) -> str:
    """A percentage to one decimal, '–' for a simulator that did not run (NaN)."""
    return "–" if math.isnan(x) else f"{x:.1f}"


def markdown(doc: dict) -> str:
    lines = [f"{doc['policy']}, {doc['protocol']}, {doc['agent_trials']} agent-trials per simulator "
             f"(episodes 0-{doc['episodes'] - 1}, seed {doc['seed']}); collisions robot/obstacle/wall", "",
             "| variant | SR surrogate % | SR PyBullet % | gap (points) | paired agreement % | "
             "collisions surrogate | collisions PyBullet | agreement with the first row: surrogate / PyBullet % |",
             "|---|---|---|---|---|---|---|---|"]
    for r in doc["rows"]:
        gap = "–" if math.isnan(r["gap"]) else f"{r['gap']:+.1f}"
        lines.append(f"| {r['variant']} | {r['SR_surrogate']:.1f} | {_pct(r['SR_pybullet'])} | {gap} | "
                     f"{_pct(r['agreement'])} | {r['kinds_surrogate']} | {r['kinds_pybullet']} | "
                     f"{r['self_surrogate']:.1f} / {_pct(r['self_pybullet'])} |")
    return "\n".join(lines)


@dataclass(frozen=True)
class FidelityGapConfig:
    """``python benchmarks/fidelity_gap.py``: every field is a flag."""

    checkpoint: str = "checkpoints/lstp"
    """run folder, checkpoint folder, or 'orca'"""
    protocol: str = "table2-orig"
    """evaluation protocol (table1, table2, table1-orig, table2-orig)"""
    episodes: int = 20
    """episodes (agent-trials = episodes x agents)"""
    seed: int = 0
    """evaluation seed (the scenes of lstp_jax.evaluate)"""
    variants: str = "all"
    """'all' or comma-separated variant names"""
    max_steps: Optional[int] = None
    """T_max in 60 Hz steps (default: the protocol's)"""
    json: Optional[str] = None
    """write the per-variant comparisons and records here"""
    workers: int = 1
    """PyBullet episodes run in this many processes at once (one core each; same results)"""
    no_progress: bool = False
    """no progress lines on stderr"""
    surrogate_only: bool = False
    """run no PyBullet: only variants that leave PyBullet alone (the surrogate's self-agreement)"""


def main(argv=None) -> int:
    args = parse(FidelityGapConfig, argv, prog="python benchmarks/fidelity_gap.py", description=__doc__.split("\n\n")[0])
    if args.protocol not in PROTOCOLS:
        print(f"error: --protocol {args.protocol!r} is invalid; allowed: {', '.join(PROTOCOLS)}", file=sys.stderr)
        return 2
    if args.episodes < 1 or args.workers < 1 or (args.max_steps is not None and args.max_steps < 1):
        print("error: --episodes, --workers and --max-steps must be >= 1", file=sys.stderr)
        return 2
    names = VARIANT_NAMES if args.variants == "all" else tuple(n.strip() for n in args.variants.split(",") if n.strip())
    bad = [n for n in names if n not in VARIANT_NAMES]
    if bad or not names:
        print(f"error: unknown variant(s) {bad}; known: {', '.join(VARIANT_NAMES)}", file=sys.stderr)
        return 2
    if args.json and not Path(args.json).absolute().parent.is_dir():
        print(f"error: output folder of {args.json!r} does not exist", file=sys.stderr)
        return 2
    if pe._PYBULLET_ERROR is not None and not args.surrogate_only:
        print(f"error: {pe._PYBULLET_ERROR}", file=sys.stderr)
        return 2
    try:
        doc = run(args.checkpoint, args.protocol, args.episodes, args.seed, names, args.max_steps,
                  progress=not args.no_progress, workers=args.workers, surrogate_only=args.surrogate_only)
    except pe.EvalError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(markdown(doc))
    if args.json:
        doc["command"] = " ".join(["python", "benchmarks/fidelity_gap.py"] + list(argv if argv is not None else sys.argv[1:]))
        write_json(args.json, doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
