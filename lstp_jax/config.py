"""Typed, frozen configuration of the simulator (SPEC §2-§6).

Every number of the spec lives here as a field with the spec's default, grouped by concern.
Configs are frozen (hashable) dataclasses so they can be closed over by ``jax.jit``.
``preset(name)`` returns the curriculum / evaluation presets; ``Config.without_noise()``
switches every noise source off; ``Config.validate()`` raises ``ValueError`` naming the
offending field and its allowed range.

Search for a spec number here: e.g. ``beam_count`` (130), ``arrival_radius`` (0.1),
``buffer_len`` (300), ``max_steps`` (2500).
"""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field, replace
from typing import Any, Literal

SHAPES = ("sphere", "cube", "capsule", "cylinder")
"""Obstacle shape names; their index is the integer shape id used in arrays."""
PROGRESS_MEASURES = ("distance_angle", "distance", "geodesic")
"""What the goal term may measure progress on (``RewardConfig.progress``)."""


@dataclass(frozen=True)
class RobotConfig:
    """The robot body and its command limits (SPEC §2)."""

    radius: float = 0.18  # m, disk (orig: Kobuki base cylinder 0.176 m)
    v_max: float = 1.0  # m/s, linear speed in [0, v_max]
    w_max: float = math.pi  # rad/s, angular speed in [-w_max, w_max]
    dt: float = 1.0 / 60.0  # s, control period (60 Hz)


@dataclass(frozen=True)
class LidarConfig:
    """The 2D LiDAR and the observation built from it (SPEC §2)."""

    beam_count: int = 130
    fov: float = math.pi  # rad, centred on the heading; beam 0 on the right
    max_range: float = 4.0  # m, from the robot centre
    noise_std: float = 0.01  # m, additive Gaussian
    noise_clip: float = 0.01  # m, noise clipped to +-noise_clip
    dropout: float = 0.0  # probability that a beam reads max range
    frames: int = 5  # frame stack, oldest first
    frame_stride: int = 1  # control steps between the stacked frames (SPEC: 1, consecutive scans)
    goal_clip: float = 4.0  # m, goal distance feature clipped to (0, goal_clip]
    stall_progress: float = 0.1  # m: the stall clock restarts when the goal distance falls this far below its best
    broad_phase_k: int = 0  # >0: ray-cast only the k nearest obstacles (0: all)

    @property
    def history(self) -> int:
        """Scans the environment keeps to build one stack: (frames - 1) * frame_stride + 1."""
        return (self.frames - 1) * self.frame_stride + 1


@dataclass(frozen=True)
class DynamicsConfig:
    """Differential drive, actuator limits and slip noise (SPEC §3)."""

    wheel_separation: float = 0.16  # m (TurtleBot3 Burger)
    wheel_accel_max: float = 6.0  # m/s^2, rate limit on each wheel's rim speed
    slip_std: float = 0.02  # multiplicative wheel-speed error, std (resampled each step)
    slip_clip: float = 0.06  # multiplicative error clipped to +-slip_clip
    lateral_slip_std: float = 0.005  # m/s, sideways slip velocity, std
    collision_bisections: int = 6  # bisection steps that stop motion at contact


@dataclass(frozen=True)
class WorldConfig:
    """Arena, obstacles and start/goal placement (SPEC §4)."""

    arena: tuple[float, float] = (8.0, 8.0)  # m, centred on the origin
    num_agents: int = 1
    num_obstacles: int = 30
    shapes: tuple[str, ...] = SHAPES  # drawn uniformly from these
    sphere_radius: float = 0.5
    cube_size: float = 1.0
    capsule_radius: float = 0.5
    capsule_length: float = 2.0  # cylinder part; the stadium is 3 m x 1 m overall
    cylinder_radius: float = 0.5
    walls: bool = False  # add four boundary walls
    wall_thickness: float = 0.1
    start_clearance: float = 0.3  # m, start/goal point to every obstacle footprint
    start_separation: float = 1.0  # m, between any two starts, and any two goals
    min_goal_distance: float = 3.0  # m, start to goal
    layout: Literal["random", "circle", "mixed"] = "random"  # starts/goals: random (SPEC §4), on a
    #   circle, or "mixed": each scene a circle swap with probability circle_fraction, else random
    circle_radius: float = 17.0  # m, layout "circle": starts evenly on this circle, facing the
    #   centre, goals antipodal (the original code's test set-up: radius 17 around 20 x 20 m)
    circle_fraction: float = 0.5  # layout "mixed": share of scenes that are circle swaps; in those,
    #   obstacles closer than start_clearance to a start or goal are removed (not a SPEC constant)
    candidates: int = 512  # rejection-sampling budget per scene (points drawn at once)
    pool_size: int = 128  # valid points kept for re-spawns and new goals


@dataclass(frozen=True)
class RewardConfig:
    """R = r_g + r_c (SPEC §5)."""

    obstacle_reward: Literal["hs", "conventional"] = "hs"
    arrival_radius: float = 0.1  # m
    r_arrival: float = 2.0
    w_goal: float = 3.5  # progress weight
    r_collision: float = -2.0
    collision_distance: float = 0.01  # m, clearance below which it is a collision
    hs_coef: float = 0.05  # c_hs
    hs_tau: float = 0.125  # s, predicted heading = w * hs_tau
    hs_sigma: float = 0.1  # Gaussian std as a fraction of the field of view
    hs_weight_sum: float = 0.5  # sum of the HS weights (of one side with "one_sided", see below)
    hs_normalisation: Literal["one_sided", "two_sided"] = "one_sided"
    """one_sided (orig, SPEC §5): the kernel is normalised as a one-sided kernel over the beams
    (sum over k = 0..B-1 of g(k * beam spacing) = hs_weight_sum) and mirrored about the heading,
    so each side sums to ~hs_weight_sum and both to ~2 hs_weight_sum; two_sided: the whole kernel
    sums to hs_weight_sum (this project before the spec's correction)"""
    progress: Literal["distance_angle", "distance", "geodesic"] = "distance_angle"
    """the goal term w_goal * (m_prev - m_now) on m = ||[d, psi]|| (orig, SPEC §5: turning towards
    the goal pays; d in m, psi in rad, d unclipped), on m = d alone, or (``geodesic``, not in the
    paper; training only) on ||[g, psi_g]||: g the shortest collision-free way to the goal among the
    static obstacles and psi_g the angle to the direction it leaves the robot, read from a distance
    field (``lstp_jax.geodesic``); the spec's measure where the field has no value"""
    geodesic_res: float = 0.1  # m, cell size of the geodesic field (``progress = "geodesic"``)
    geodesic_margin: float = 1.0  # m, the field's grid covers the arena plus this on each side
    geodesic_budget: int = 2
    """geodesic fields computed per step, shared by a whole ``jax.vmap`` batch: an agent whose goal
    changed waits for its field (rewarded on the spec's measure meanwhile) when more need one"""
    proximity_coef: float = 0.03
    proximity_distance: float = 1.0  # m, the proximity term applies below this min scan
    pass_coef: float = 0.0
    """right-hand passing norm (not in the paper; 0 = off): -pass_coef per step for each other robot
    within ``pass_distance`` ahead that closes in and would pass on the robot's right (the side of
    its closest-approach point at the current velocities). Every robot keeping the others on its
    left is a convention that a symmetric meeting (the circle swap) cannot find by itself
    (``reward.passing_penalty``; docs/training-log.md, attempt 17)"""
    pass_distance: float = 2.0  # m, centre to centre, the reach of the passing norm
    pass_width: float = 0.0
    """m, the margin the passing norm asks for: a robot ahead is priced unless its closest-approach
    point lies at least this far to the left of the robot's heading line (0: any point on the left
    passes; > 0 also prices a narrow pass on the left, so the convention it asks for is wide)"""
    corridor_coef: float = 0.0
    """swept-corridor price (not in the paper; 0 = off): up to -corridor_coef per step, rising
    linearly as the time until the robot's body, driving straight on at its forward speed, comes
    within ``corridor_margin`` of a scanned point falls below ``corridor_horizon``. Zero when the
    robot stands or nothing lies in its path, so it prices passing close at speed, not being near
    clutter (``reward.corridor_penalty``; docs/training-log.md, session 13)"""
    time_coef: float = 0.0
    """time price (not in the paper; 0 = off): -time_coef on every step that is not an arrival or a
    collision, so standing still is no longer free (docs/training-log.md, attempt 22: a collision
    at -20 turns into robots that freeze at their start)"""
    corridor_margin: float = 0.1  # m beyond the body radius
    corridor_horizon: float = 1.0  # s
    ttc_coef: float = 0.0
    """robot time-to-collision price (not in the paper; 0 = off): up to -ttc_coef per step, rising
    linearly as the time until another robot's body, both driving on at their current velocities,
    comes within ``ttc_margin`` of this one's falls below ``ttc_horizon`` (the nearest such robot
    counts). Zero when no robot closes in, so it prices a collision course with a moving robot, not
    being near one (``reward.ttc_penalty``; docs/training-log.md, probe of session 31)"""
    ttc_margin: float = 0.1  # m between the two bodies
    ttc_horizon: float = 1.0  # s


REWARD_CALIBRATIONS: dict[str, dict] = {
    "paper": {},
    "calibrated": {"r_collision": -10.0},
    "calibrated-rh": {"r_collision": -10.0, "pass_coef": 0.05},
    "calibrated-rh-wide": {"r_collision": -10.0, "pass_coef": 0.1, "pass_distance": 3.0, "pass_width": 1.0},
}
"""Named reward calibrations: ``RewardConfig`` overrides on top of the paper's constants (SPEC §5).
``calibrated`` prices a collision at -10 (paper -2): with the HS and proximity terms costing
~0.05-0.1 per step near clutter, -2 made crashing out of a pocket cheaper than driving on
(docs/training-log.md; issue "Training that holds", hypothesis 1). ``calibrated-rh`` adds the
right-hand passing norm (``RewardConfig.pass_coef``); ``calibrated-rh-wide`` asks for a wide pass: others
kept at least 1 m to the left at the closest approach, within 3 m, at 0.1 per robot and step
(docs/training-log.md, attempt 21)."""


@dataclass(frozen=True)
class ReplayConfig:
    """Local replay of near-failure states (SPEC §6)."""

    enabled: bool = True
    buffer_len: int = 300  # N, states kept per agent; restore N steps back
    max_collisions: int = 3  # K: more collisions than this since a fresh start -> re-spawn
    on_arrival: Literal["new_goal", "replay"] = "new_goal"


@dataclass(frozen=True)
class EpisodeConfig:
    """Episode limits and mode (SPEC §6)."""

    max_steps: int = 2500  # T_max, then the whole scene is re-drawn
    mode: Literal["train", "eval"] = "train"  # eval: no replay, finished agents freeze
    static_fraction: float = 0.0  # training mode only (not a SPEC constant; probe 45): each robot of a
    #   scene stands still for the whole scene with this probability, a static disk as the evaluation's
    #   finished robots are (SPEC §6); the trainer leaves its samples out of the PPO loss


@dataclass(frozen=True)
class Config:
    """The whole environment configuration."""

    name: str = "single-30"
    robot: RobotConfig = field(default_factory=RobotConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    dynamics: DynamicsConfig = field(default_factory=DynamicsConfig)
    world: WorldConfig = field(default_factory=WorldConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    episode: EpisodeConfig = field(default_factory=EpisodeConfig)

    # -- derived / convenience -------------------------------------------------------------
    def without_noise(self) -> "Config":
        """The same config with every noise source (sensor, dropout, slip) off."""
        return replace(
            self,
            lidar=replace(self.lidar, noise_std=0.0, dropout=0.0),
            dynamics=replace(self.dynamics, slip_std=0.0, lateral_slip_std=0.0),
        )

    def eval_mode(self) -> "Config":
        """Evaluation mode: no replay, finished agents freeze (SPEC §6)."""
        return replace(self, episode=replace(self.episode, mode="eval"))

    def override(self, **groups: dict[str, Any]) -> "Config":
        """``cfg.override(robot={"dt": 1/40})``: replace fields group by group, validated."""
        kw = {}
        for g, vals in groups.items():
            if g == "name":
                kw["name"] = vals
                continue
            if not hasattr(self, g):
                raise ValueError(f"unknown config group {g!r}; groups: {[f.name for f in dataclasses.fields(self)][1:]}")
            sub = getattr(self, g)
            names = {f.name for f in dataclasses.fields(sub)}
            bad = set(vals) - names
            if bad:
                raise ValueError(f"unknown field(s) {sorted(bad)} in config group {g!r}; fields: {sorted(names)}")
            kw[g] = replace(sub, **vals)
        return replace(self, **kw).validate()

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @staticmethod
    def from_dict(d: dict) -> "Config":
        groups = {f.name: f.type for f in dataclasses.fields(Config)}
        kw: dict[str, Any] = {}
        classes = {
            "robot": RobotConfig, "lidar": LidarConfig, "dynamics": DynamicsConfig,
            "world": WorldConfig, "reward": RewardConfig, "replay": ReplayConfig,
            "episode": EpisodeConfig,
        }
        for k, v in d.items():
            if k == "name":
                kw["name"] = v
            elif k in classes:
                cls = classes[k]
                names = {f.name for f in dataclasses.fields(cls)}
                vals = {}
                for kk, vv in v.items():
                    if kk not in names:
                        raise ValueError(f"unknown field {k}.{kk} in config dict")
                    if isinstance(vv, list):
                        vv = tuple(vv)
                    vals[kk] = vv
                kw[k] = cls(**vals)
            elif k not in groups:
                raise ValueError(f"unknown config group {k!r} in config dict")
        return Config(**kw).validate()

    # -- validation ------------------------------------------------------------------------
    def validate(self) -> "Config":
        """Raise ValueError naming the field and the allowed range; return self if valid."""
        r, li, dy, w, rw, rp, ep = (self.robot, self.lidar, self.dynamics, self.world,
                                   self.reward, self.replay, self.episode)

        def need(ok: bool, fieldname: str, value: Any, allowed: str) -> None:
            if not ok:
                raise ValueError(f"config field {fieldname} = {value!r} is invalid; allowed: {allowed}")

        def pos(v, n):
            need(isinstance(v, (int, float)) and math.isfinite(v) and v > 0, n, v, "a finite number > 0")

        def nonneg(v, n):
            need(isinstance(v, (int, float)) and math.isfinite(v) and v >= 0, n, v, "a finite number >= 0")

        pos(r.radius, "robot.radius")
        pos(r.v_max, "robot.v_max")
        pos(r.w_max, "robot.w_max")
        pos(r.dt, "robot.dt")
        need(isinstance(li.beam_count, int) and li.beam_count >= 2, "lidar.beam_count", li.beam_count, "an integer >= 2")
        need(0 < li.fov <= 2 * math.pi, "lidar.fov", li.fov, "(0, 2*pi] rad")
        pos(li.max_range, "lidar.max_range")
        nonneg(li.noise_std, "lidar.noise_std")
        nonneg(li.noise_clip, "lidar.noise_clip")
        need(0.0 <= li.dropout < 1.0, "lidar.dropout", li.dropout, "[0, 1)")
        need(isinstance(li.frames, int) and li.frames >= 1, "lidar.frames", li.frames, "an integer >= 1")
        need(isinstance(li.frame_stride, int) and li.frame_stride >= 1, "lidar.frame_stride", li.frame_stride,
             "an integer >= 1 (1: consecutive scans)")
        pos(li.goal_clip, "lidar.goal_clip")
        pos(li.stall_progress, "lidar.stall_progress")
        need(isinstance(li.broad_phase_k, int) and li.broad_phase_k >= 0, "lidar.broad_phase_k", li.broad_phase_k,
             "an integer >= 0 (0 = cast against every obstacle)")
        pos(dy.wheel_separation, "dynamics.wheel_separation")
        pos(dy.wheel_accel_max, "dynamics.wheel_accel_max")
        nonneg(dy.slip_std, "dynamics.slip_std")
        need(0 <= dy.slip_clip < 1, "dynamics.slip_clip", dy.slip_clip, "[0, 1)")
        nonneg(dy.lateral_slip_std, "dynamics.lateral_slip_std")
        need(isinstance(dy.collision_bisections, int) and dy.collision_bisections >= 0,
             "dynamics.collision_bisections", dy.collision_bisections, "an integer >= 0")
        need(len(w.arena) == 2 and all(isinstance(a, (int, float)) and a > 0 for a in w.arena),
             "world.arena", w.arena, "(width, height) with both > 0 m")
        need(isinstance(w.num_agents, int) and w.num_agents >= 1, "world.num_agents", w.num_agents, "an integer >= 1")
        need(isinstance(w.num_obstacles, int) and w.num_obstacles >= 0, "world.num_obstacles", w.num_obstacles,
             "an integer >= 0")
        need(len(w.shapes) >= 1 and all(s in SHAPES for s in w.shapes), "world.shapes", w.shapes,
             f"a non-empty subset of {SHAPES}")
        for n in ("sphere_radius", "cube_size", "capsule_radius", "capsule_length", "cylinder_radius",
                  "wall_thickness", "start_separation"):
            pos(getattr(w, n), f"world.{n}")
        nonneg(w.start_clearance, "world.start_clearance")
        need(w.layout in ("random", "circle", "mixed"), "world.layout", w.layout, "'random', 'circle' or 'mixed'")
        need(isinstance(w.circle_fraction, (int, float)) and 0.0 <= w.circle_fraction <= 1.0,
             "world.circle_fraction", w.circle_fraction, "[0, 1]")
        pos(w.circle_radius, "world.circle_radius")
        nonneg(w.min_goal_distance, "world.min_goal_distance")
        need(isinstance(w.candidates, int) and w.candidates >= 8, "world.candidates", w.candidates, "an integer >= 8")
        # packing bound: disks of diameter start_separation must fit in the arena
        cap = int((w.arena[0] / w.start_separation + 1) * (w.arena[1] / w.start_separation + 1))
        need(w.num_agents <= cap // 2, "world.num_agents", w.num_agents,
             f"at most {cap // 2} agents in a {w.arena[0]} x {w.arena[1]} m arena with "
             f"start_separation {w.start_separation} m")
        need(isinstance(w.pool_size, int) and 2 * w.num_agents <= w.pool_size <= w.candidates,
             "world.pool_size", w.pool_size, f"an integer in [2*num_agents, candidates] = "
             f"[{2 * w.num_agents}, {w.candidates}]")
        need(w.min_goal_distance < math.hypot(*w.arena), "world.min_goal_distance", w.min_goal_distance,
             f"less than the arena diagonal {math.hypot(*w.arena):.2f} m")
        need(rw.obstacle_reward in ("hs", "conventional"), "reward.obstacle_reward", rw.obstacle_reward,
             "'hs' or 'conventional'")
        need(rw.progress in PROGRESS_MEASURES, "reward.progress", rw.progress, ", ".join(PROGRESS_MEASURES))
        pos(rw.geodesic_res, "reward.geodesic_res")
        nonneg(rw.geodesic_margin, "reward.geodesic_margin")
        need(isinstance(rw.geodesic_budget, int) and rw.geodesic_budget >= 1, "reward.geodesic_budget",
             rw.geodesic_budget, "an integer >= 1")
        need(rw.hs_normalisation in ("one_sided", "two_sided"), "reward.hs_normalisation", rw.hs_normalisation,
             "one_sided, two_sided")
        pos(rw.arrival_radius, "reward.arrival_radius")
        nonneg(rw.collision_distance, "reward.collision_distance")
        pos(rw.hs_sigma, "reward.hs_sigma")
        nonneg(rw.hs_tau, "reward.hs_tau")
        pos(rw.hs_weight_sum, "reward.hs_weight_sum")
        nonneg(rw.hs_coef, "reward.hs_coef")
        nonneg(rw.proximity_coef, "reward.proximity_coef")
        nonneg(rw.proximity_distance, "reward.proximity_distance")
        nonneg(rw.pass_coef, "reward.pass_coef")
        pos(rw.pass_distance, "reward.pass_distance")
        nonneg(rw.pass_width, "reward.pass_width")
        nonneg(rw.corridor_coef, "reward.corridor_coef")
        nonneg(rw.time_coef, "reward.time_coef")
        nonneg(rw.corridor_margin, "reward.corridor_margin")
        pos(rw.corridor_horizon, "reward.corridor_horizon")
        nonneg(rw.ttc_coef, "reward.ttc_coef")
        nonneg(rw.ttc_margin, "reward.ttc_margin")
        pos(rw.ttc_horizon, "reward.ttc_horizon")
        need(isinstance(rp.buffer_len, int) and rp.buffer_len >= 1, "replay.buffer_len", rp.buffer_len,
             "an integer >= 1")
        need(isinstance(rp.max_collisions, int) and rp.max_collisions >= 0, "replay.max_collisions",
             rp.max_collisions, "an integer >= 0")
        need(rp.on_arrival in ("new_goal", "replay"), "replay.on_arrival", rp.on_arrival, "'new_goal' or 'replay'")
        need(isinstance(ep.max_steps, int) and ep.max_steps >= 1, "episode.max_steps", ep.max_steps, "an integer >= 1")
        need(ep.mode in ("train", "eval"), "episode.mode", ep.mode, "'train' or 'eval'")
        need(isinstance(ep.static_fraction, (int, float)) and 0.0 <= ep.static_fraction < 1.0,
             "episode.static_fraction", ep.static_fraction, "a number in [0, 1)")
        return self


PRESETS: dict[str, Config] = {
    "single-5": Config(name="single-5", world=WorldConfig(arena=(8.0, 8.0), num_agents=1, num_obstacles=5)),
    "single-15": Config(name="single-15", world=WorldConfig(arena=(8.0, 8.0), num_agents=1, num_obstacles=15)),
    "single-30": Config(name="single-30", world=WorldConfig(arena=(8.0, 8.0), num_agents=1, num_obstacles=30)),
    # the original code's test worlds (not the spec's): obstacle centres uniform in 20 x 20 m,
    # robots on a circle of radius 17 m crossing it to the antipodal point
    "orig-single-30": Config(name="orig-single-30", world=WorldConfig(
        arena=(20.0, 20.0), num_agents=1, num_obstacles=30, layout="circle", circle_radius=17.0)),
    "orig-multi-10": Config(name="orig-multi-10", world=WorldConfig(
        arena=(20.0, 20.0), num_agents=10, num_obstacles=35, layout="circle", circle_radius=17.0)),
    "multi-10": Config(name="multi-10", world=WorldConfig(arena=(10.0, 10.0), num_agents=10, num_obstacles=35)),
    # training stage (not SPEC §4): multi-10's world, half of its scenes ten robots swapping across
    # a 4 m circle (the meeting in the middle of the original code's Table II test)
    "multi-10-swap": Config(name="multi-10-swap", world=WorldConfig(
        arena=(10.0, 10.0), num_agents=10, num_obstacles=35, layout="mixed", circle_radius=4.0,
        circle_fraction=0.5)),
    # training stage (not SPEC §4, probe 44): multi-10-swap with the swap's circle of radius 8 m around
    # the 10 x 10 m field (robots start 3 m outside it, as the original code's test starts them 7 m
    # outside its 20 x 20 m field), so that the robots meet after a run-up, as in that test
    "multi-10-swap-r8": Config(name="multi-10-swap-r8", world=WorldConfig(
        arena=(10.0, 10.0), num_agents=10, num_obstacles=35, layout="mixed", circle_radius=8.0,
        circle_fraction=0.5)),
    # training stage (not SPEC §4): the original code's own training scenario, its test world with
    # the robots on a circle of radius 15 m (train.py's create_env) instead of the test's 17 m
    "orig-multi-10-r15": Config(name="orig-multi-10-r15", world=WorldConfig(
        arena=(20.0, 20.0), num_agents=10, num_obstacles=35, layout="circle", circle_radius=15.0)),
}
"""Curriculum stages / evaluation presets of SPEC §4."""

SINGLE_ROBOT_STAGES: tuple[str, ...] = tuple(
    k for k, v in PRESETS.items() if v.world.num_agents == 1 and v.world.layout == "random")
"""The presets of one robot among randomly placed obstacles: the worlds the planner expert and its
imitation draw scenes from."""


def preset(name: str) -> Config:
    """Return a preset config: ``single-5``, ``single-30`` or ``multi-10`` (SPEC §4), or
    ``single-15``, an optional intermediate curriculum stage (not in the spec), or
    ``orig-single-30`` / ``orig-multi-10``, the original code's test worlds (``layout="circle"``)."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; known presets: {sorted(PRESETS)}")
    return PRESETS[name].validate()
