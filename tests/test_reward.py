"""HS weights, the obstacle rewards and the goal reward on hand-built cases."""
import math

import jax.numpy as jnp
import numpy as np
import pytest

from lstp_jax import reward as R
from lstp_jax.config import preset
from lstp_jax.sensor import beam_angles


@pytest.fixture(scope="module")
def cfg():
    return preset("single-30")


@pytest.fixture(scope="module")
def two_sided(cfg):
    return cfg.override(reward={"hs_normalisation": "two_sided"})


@pytest.mark.parametrize("w", [0.0, 1.0, -2.0, math.pi])
def test_hs_weights_one_sided_normalisation(cfg, w):
    """SPEC §5 (orig): a one-sided kernel over the 130 beams sums to 0.5, mirrored about the
    heading; brute force over the beam offsets k * spacing."""
    wts = np.asarray(R.hs_weights(jnp.array([w]), cfg.lidar, cfg.reward))[0]
    ang = np.asarray(beam_angles(cfg.lidar), np.float64)
    sig = 0.1 * math.pi
    spacing = math.pi / 129
    norm = sum(math.exp(-0.5 * (k * spacing / sig) ** 2) for k in range(130))
    want = 0.5 * np.exp(-0.5 * ((ang - w * 0.125) / sig) ** 2) / norm
    np.testing.assert_allclose(wts, want, rtol=1e-4, atol=1e-8)
    if w == 0.0:  # heading between beams 64 and 65: both sides nearly whole, ~0.97 in all
        assert 0.95 < wts.sum() < 1.0


@pytest.mark.parametrize("w", [0.0, 1.0, -2.0, math.pi])
def test_hs_weights_sum_and_peak(two_sided, w):
    cfg = two_sided
    wts = np.asarray(R.hs_weights(jnp.array([w]), cfg.lidar, cfg.reward))[0]
    assert wts.sum() == pytest.approx(0.5, abs=1e-6)
    ang = np.asarray(beam_angles(cfg.lidar))
    assert np.argmax(wts) == np.argmin(np.abs(ang - w * 0.125))
    # Gaussian shape: ratio between two beams equals the closed form
    sig = 0.1 * math.pi
    i, j = 10, 70
    assert wts[i] / wts[j] == pytest.approx(math.exp(-((ang[i] - w / 8) ** 2 - (ang[j] - w / 8) ** 2) / (2 * sig ** 2)), rel=1e-4)


def test_free_space_costs_nothing(cfg):
    z = jnp.full((1, 130), 4.0)
    assert float(R.obstacle_reward(z, jnp.zeros(1), cfg.lidar, cfg.reward)[0]) == 0.0


def test_uniform_wall_one_sided(cfg):
    # every beam reads 2 m: HS = -0.05 * (sum of the weights) * (4 - 2)
    z = jnp.full((1, 130), 2.0)
    wsum = float(np.asarray(R.hs_weights(jnp.array([0.7]), cfg.lidar, cfg.reward)).sum())
    assert 0.9 < wsum < 1.0
    got = float(R.obstacle_reward(z, jnp.array([0.7]), cfg.lidar, cfg.reward)[0])
    assert got == pytest.approx(-0.05 * wsum * 2.0, abs=1e-6)


def test_uniform_wall_hand_computed(two_sided):
    cfg = two_sided
    # every beam reads 2 m: HS = -0.05 * 0.5 * (4 - 2) = -0.05; min z = 2 >= 1: no proximity
    z = jnp.full((1, 130), 2.0)
    assert float(R.obstacle_reward(z, jnp.array([0.7]), cfg.lidar, cfg.reward)[0]) == pytest.approx(-0.05, abs=1e-6)
    # every beam reads 0.5 m: HS = -0.05*0.5*3.5 = -0.0875, proximity = -0.03*(1-0.5) = -0.015
    z = jnp.full((1, 130), 0.5)
    assert float(R.obstacle_reward(z, jnp.array([0.0]), cfg.lidar, cfg.reward)[0]) == pytest.approx(-0.1025, abs=1e-6)
    conv = cfg.override(reward={"obstacle_reward": "conventional"})
    assert float(R.obstacle_reward(z, jnp.array([0.0]), conv.lidar, conv.reward)[0]) == pytest.approx(-0.015, abs=1e-7)


def test_goal_measure():
    rw = preset("single-30").reward
    d, psi = jnp.array([3.0, 1.0]), jnp.array([4.0, 0.0])
    np.testing.assert_allclose(np.asarray(R.goal_measure(d, psi, rw)), [5.0, 1.0], rtol=1e-6)
    rd = preset("single-30").override(reward={"progress": "distance"}).reward
    np.testing.assert_allclose(np.asarray(R.goal_measure(d, psi, rd)), [3.0, 1.0])


def test_turning_towards_the_goal_pays_in_the_env():
    """A robot turning in place towards a goal behind it: ||[d, psi]|| shrinks, so the step pays
    w_goal * (m_prev - m_now) > 0 with the default progress, nothing with progress = distance."""
    from lstp_jax.env import NavEnv
    from lstp_jax.scenario import scene_from_dict
    import jax
    out = {}
    for prog in ("distance_angle", "distance"):
        c = preset("single-30").override(reward={"progress": prog}).without_noise()
        scene = scene_from_dict({"arena": [8, 8], "obstacles": [],
                                 "agents": [{"x": 0.0, "y": 0.0, "yaw": 0.0, "goal": [-3.0, 0.5]}]}, c)
        env = NavEnv(c, scene)
        st, _ = env.reset(jax.random.PRNGKey(0))
        st2, _, r, _, _ = env.step_command(jax.random.PRNGKey(1), st, jnp.array([[0.0, 3.0]]))
        out[prog] = (float(r[0]), st, st2)
    r_da, st, st2 = out["distance_angle"]
    psi = lambda s: math.atan2(0.5 - float(s.pos[0, 1]), -3.0 - float(s.pos[0, 0])) - float(s.yaw[0])
    wrap = lambda a: (a + math.pi) % (2 * math.pi) - math.pi
    d = lambda s: math.hypot(-3.0 - float(s.pos[0, 0]), 0.5 - float(s.pos[0, 1]))
    want = 3.5 * (math.hypot(d(st), wrap(psi(st))) - math.hypot(d(st2), wrap(psi(st2))))
    assert want > 0.01 and r_da == pytest.approx(want, abs=2e-4)
    assert abs(out["distance"][0]) < 1e-3


def test_single_blocked_beam(cfg):
    # one beam (the predicted-heading beam for w=0 is beam 64/65) reads 1 m, the rest free
    z = np.full((1, 130), 4.0, np.float32)
    z[0, 64] = 1.0
    wts = np.asarray(R.hs_weights(jnp.zeros(1), cfg.lidar, cfg.reward))[0]
    expect = -0.05 * wts[64] * 3.0
    assert float(R.obstacle_reward(jnp.asarray(z), jnp.zeros(1), cfg.lidar, cfg.reward)[0]) == pytest.approx(expect, rel=1e-5)


def test_goal_arrival_collision(cfg):
    z = jnp.full((3, 130), 4.0)
    prev = jnp.array([2.0, 2.0, 0.15])
    now = jnp.array([1.9, 2.05, 0.05])
    arrived = jnp.array([False, False, True])
    collided = jnp.array([False, True, False])
    r = np.asarray(R.reward(prev, now, z, jnp.zeros(3), arrived, collided, cfg.lidar, cfg.reward))
    np.testing.assert_allclose(r, [3.5 * 0.1, 3.5 * -0.05 - 2.0, 2.0], atol=1e-6)


# -- the right-hand passing norm (RewardConfig.pass_coef; off in the paper's constants) -----------

def _rw(coef=0.05, dist=2.0, width=0.0):
    return preset("multi-10").override(reward={"pass_coef": coef, "pass_distance": dist, "pass_width": width}).reward


def test_passing_norm_closed_form_cases():
    """Robot 0 at the origin heading +x at 1 m/s; robot 1 1.5 m ahead, oncoming at 1 m/s with a
    lateral offset: passing on 0's right (offset -0.3 m) costs pass_coef, on its left nothing; so
    do a robot behind, one moving away, one out of reach, a zero coefficient and a masked robot."""
    rw = _rw()
    yaw = jnp.array([0.0, math.pi])
    vel = jnp.array([[1.0, 0.0], [-1.0, 0.0]])
    pen = lambda p1, v=vel, y=yaw, r=rw, **kw: np.asarray(R.passing_penalty(jnp.array([[0.0, 0.0], p1]), y, v, r, **kw))
    np.testing.assert_allclose(pen([1.5, -0.3]), [-0.05, -0.05])  # each passes the other on its right
    np.testing.assert_allclose(pen([1.5, 0.3]), [0.0, 0.0])  # each keeps the other on its left
    assert pen([-1.5, -0.3], v=jnp.array([[1.0, 0.0], [2.0, 0.0]]))[0] == 0.0  # behind, and pulling away
    assert pen([1.5, -0.3], v=jnp.array([[1.0, 0.0], [1.5, 0.0]]))[0] == 0.0  # ahead but moving away
    assert pen([2.5, -0.3])[0] == 0.0  # out of reach (2 m)
    assert pen([2.5, -0.3], r=_rw(dist=3.0))[0] == -0.05
    assert pen([1.5, -0.3], r=_rw(coef=0.0))[0] == 0.0
    assert pen([1.5, -0.3], mask=jnp.array([True, False]))[0] == 0.0
    # a robot standing still ahead and to the right, approached head on: passed on the right
    assert pen([1.0, -0.4], v=jnp.array([[1.0, 0.0], [0.0, 0.0]]))[0] == -0.05
    assert pen([1.0, 0.4], v=jnp.array([[1.0, 0.0], [0.0, 0.0]]))[0] == 0.0
    # pass_width 1 m: a pass on the left closer than 1 m is priced too, a wider one is not
    np.testing.assert_allclose(pen([1.5, 0.3], r=_rw(width=1.0)), [-0.05, -0.05])
    np.testing.assert_allclose(pen([1.5, 1.2], r=_rw(width=1.0)), [0.0, 0.0])
    np.testing.assert_allclose(pen([1.5, -1.2], r=_rw(width=1.0)), [-0.05, -0.05])


@pytest.mark.parametrize("width", [0.0, 0.8])
def test_passing_norm_against_a_brute_force_rollout(width):
    """Random pairs: the side of the closest approach found by stepping the relative motion on a
    fine time grid, against ``pass_width``, agrees with the closed form wherever the approach is
    not within 1 mm of the width."""
    rng = np.random.default_rng(11)
    rw = _rw(dist=3.0, width=width)
    agree = checked = 0
    for _ in range(400):
        pos = rng.uniform(-1.5, 1.5, (2, 2))
        yaw = rng.uniform(-math.pi, math.pi, 2)
        vel = rng.uniform(-1.0, 1.0, (2, 2))
        got = float(R.passing_penalty(jnp.asarray(pos, jnp.float32), jnp.asarray(yaw, jnp.float32),
                                      jnp.asarray(vel, jnp.float32), rw)[0])
        p, u = pos[1] - pos[0], vel[1] - vel[0]
        head = np.array([math.cos(yaw[0]), math.sin(yaw[0])])
        t = np.linspace(0.0, 50.0, 200001)
        track = p[None] + t[:, None] * u[None]
        k = np.argmin(np.sum(track ** 2, -1))
        miss = track[k]
        side = head[0] * miss[1] - head[1] * miss[0]
        closing = k > 0  # the distance first shrinks
        want = -0.05 if (np.dot(p, p) < 9.0 and np.dot(p, head) > 0 and closing and side < width) else 0.0
        if abs(side - width) < 1e-3 or abs(np.dot(p, head)) < 1e-6:
            continue
        checked += 1
        agree += math.isclose(got, want, abs_tol=1e-7)
    assert checked > 300 and agree == checked


def test_passing_norm_is_off_by_default_and_enters_the_env_reward():
    """The paper's constants have no norm. In the env with pass_coef, two pairs of robots meet head
    on far apart: one pair offset to each other's right, its mirror image to each other's left.
    Every other reward term is mirror-symmetric, so the first pair's step rewards are lower by
    exactly pass_coef each."""
    import jax
    from lstp_jax.env import NavEnv
    from lstp_jax.scenario import scene_from_dict
    assert preset("multi-10").reward.pass_coef == 0.0
    pair = lambda y, s: [{"x": -0.75, "y": y + 0.15 * s, "yaw": 0.0, "goal": [4.0, y + 0.15 * s]},
                         {"x": 0.75, "y": y - 0.15 * s, "yaw": math.pi, "goal": [-4.0, y - 0.15 * s]}]
    d = {"arena": [10, 10], "obstacles": [], "agents": pair(3.0, 1) + pair(-3.0, -1)}  # 6 m apart: out of range
    cfg = preset("multi-10").override(reward={"pass_coef": 0.05}).without_noise()
    env = NavEnv(cfg, scene_from_dict(d, cfg))
    state, _ = jax.jit(env.reset)(jax.random.PRNGKey(0))
    state, _, r, _, info = jax.jit(env.step_command)(jax.random.PRNGKey(1), state, jnp.ones((4, 2)) * jnp.array([1.0, 0.0]))
    assert not bool(info["collided"].any()) and np.all(np.asarray(state.vel)[:, 0] > 0)
    r = np.asarray(r)
    np.testing.assert_allclose(r[:2] - r[2:], [-0.05, -0.05], atol=1e-5)


def test_reward_calibrations_and_the_pass_coef_flag():
    """``--reward-calibration`` and ``--pass-coef`` reach the stage configs: paper = SPEC §5
    (no norm), calibrated = collision -10, calibrated-rh = that + the norm at 0.05, --pass-coef
    overrides the norm's weight in any calibration; a negative weight is refused."""
    import dataclasses
    from lstp_jax.train import TrainConfig
    rw = lambda **kw: dataclasses.replace(TrainConfig(), **kw).validate().env_config("multi-10").reward
    assert (rw().r_collision, rw().pass_coef) == (-2.0, 0.0)
    assert (rw(reward_calibration="calibrated").r_collision, rw(reward_calibration="calibrated").pass_coef) == (-10.0, 0.0)
    assert rw(reward_calibration="calibrated-rh").pass_coef == 0.05
    assert rw(reward_calibration="calibrated-rh", pass_coef=0.2).pass_coef == 0.2
    assert rw(pass_coef=0.1).pass_coef == 0.1 and rw(pass_coef=0.1).r_collision == -2.0
    wide = rw(reward_calibration="calibrated-rh-wide")
    assert (wide.r_collision, wide.pass_coef, wide.pass_distance, wide.pass_width) == (-10.0, 0.1, 3.0, 1.0)
    assert rw().pass_width == 0.0
    with pytest.raises(ValueError, match="--pass-coef"):
        rw(pass_coef=-1.0)


def test_proximity_coef_flag_overrides_the_calibration_and_scales_with_the_rate():
    """``--proximity-coef`` replaces SPEC §5's 0.03 in any calibration, leaves the other constants
    alone, and is scaled by --step-reward-hz like the spec's value; a negative or NaN weight is
    refused with the flag's name."""
    import dataclasses
    from lstp_jax.train import TrainConfig
    rw = lambda **kw: dataclasses.replace(TrainConfig(), **kw).validate().env_config("single-30").reward
    assert rw().proximity_coef == pytest.approx(0.03)
    r = rw(reward_calibration="calibrated", proximity_coef=0.3)
    assert (r.proximity_coef, r.r_collision, r.hs_coef) == (pytest.approx(0.3), -10.0, pytest.approx(0.05))
    assert rw(proximity_coef=0.3, step_reward_hz=60.0, control_hz=15.0).proximity_coef == pytest.approx(1.2)
    assert rw(step_reward_hz=60.0, control_hz=15.0).proximity_coef == pytest.approx(0.12)
    for bad in (-0.1, float("nan")):
        with pytest.raises(ValueError, match="--proximity-coef"):
            rw(proximity_coef=bad)


def test_r_collision_flag_overrides_the_calibration_and_is_not_scaled():
    """``--r-collision`` replaces the calibration's collision price (paper -2, calibrated -10),
    leaves the other constants alone, is paid once so --step-reward-hz leaves it as given, and a
    positive or NaN price is refused with the flag's name."""
    import dataclasses
    from lstp_jax.train import TrainConfig
    rw = lambda **kw: dataclasses.replace(TrainConfig(), **kw).validate().env_config("single-30").reward
    assert rw().r_collision == -2.0 and rw(reward_calibration="calibrated").r_collision == -10.0
    r = rw(reward_calibration="calibrated", r_collision=-20.0)
    assert (r.r_collision, r.proximity_coef, r.w_goal) == (-20.0, pytest.approx(0.03), 3.5)
    assert rw(r_collision=-20.0, step_reward_hz=60.0, control_hz=15.0).r_collision == -20.0
    for bad in (1.0, float("nan")):
        with pytest.raises(ValueError, match="--r-collision"):
            rw(r_collision=bad)


def test_r_arrival_flag_overrides_the_calibration_and_is_paid_once_on_arrival():
    """``--r-arrival`` replaces the arrival reward (SPEC §5: 2), is not scaled by --step-reward-hz,
    is what an arriving agent gets, and a negative or inf value is refused with the flag's name."""
    import dataclasses
    from lstp_jax.config import LidarConfig
    from lstp_jax.reward import reward
    from lstp_jax.train import TrainConfig
    rw = lambda **kw: dataclasses.replace(TrainConfig(), **kw).validate().env_config("single-30").reward
    assert rw().r_arrival == 2.0 and rw(reward_calibration="calibrated").r_arrival == 2.0
    r = rw(reward_calibration="calibrated", r_arrival=15.0)
    assert (r.r_arrival, r.r_collision, r.w_goal) == (15.0, -10.0, 3.5)
    assert rw(r_arrival=15.0, step_reward_hz=60.0, control_hz=15.0).r_arrival == 15.0
    lidar = LidarConfig()
    z = jnp.full((2, lidar.beam_count), lidar.max_range)
    got = reward(jnp.array([1.0, 1.0]), jnp.array([0.05, 0.9]), z, jnp.zeros(2), jnp.array([True, False]),
                 jnp.array([False, False]), lidar, r)
    np.testing.assert_allclose(got, [15.0, 3.5 * 0.1], atol=1e-6)
    for bad in (-1.0, float("inf")):
        with pytest.raises(ValueError, match="--r-arrival"):
            rw(r_arrival=bad)


def _corridor_rw(coef=0.1, margin=0.1, horizon=1.0):
    return preset("single-30").override(reward={"corridor_coef": coef, "corridor_margin": margin,
                                                "corridor_horizon": horizon}).reward


def _one_return(lidar, beam, rng_m):
    z = np.full((1, lidar.beam_count), lidar.max_range, np.float32)
    z[0, beam] = rng_m
    return jnp.asarray(z)


def test_corridor_price_closed_form(cfg):
    """A return straight ahead at 1 m, radius 0.18 + margin 0.1: the inflated body reaches it after
    s = 0.72 m, so at 1 m/s and a 1 s horizon the price is 0.1 (1 - 0.72); at 0.5 m/s nothing (0.72 m
    is beyond 0.5 m); standing, nothing; a max-range scan, nothing. A return beside the path,
    0.05 m outside the body, is already within the margin: the full price at any speed > 0. The
    paper's constants have no such price."""
    lidar, radius = cfg.lidar, cfg.robot.radius
    rw = _corridor_rw()
    ang = np.asarray(beam_angles(lidar))
    ahead = int(np.argmin(np.abs(ang)))
    z = _one_return(lidar, ahead, 1.0 / math.cos(ang[ahead]))  # x = 1 m exactly
    y = math.tan(ang[ahead])
    s = 1.0 - math.sqrt((radius + 0.1) ** 2 - y ** 2)
    pen = lambda z, v: float(R.corridor_penalty(z, jnp.asarray([v], jnp.float32), lidar, rw, radius)[0])
    assert pen(z, 1.0) == pytest.approx(-0.1 * (1.0 - s), abs=1e-6)
    assert pen(z, 0.5) == 0.0 and pen(z, 0.0) == 0.0
    assert pen(jnp.full((1, lidar.beam_count), lidar.max_range), 1.0) == 0.0
    side = int(np.argmin(np.abs(ang - math.radians(80))))
    rng_side = (radius + 0.05) / math.sin(ang[side])  # lateral 0.23 m, x ~ 0.04 m
    assert pen(_one_return(lidar, side, rng_side), 0.3) == pytest.approx(-0.1, abs=1e-6)
    assert preset("single-30").reward.corridor_coef == 0.0


def test_corridor_price_against_a_brute_force_march(cfg):
    """Random scans with a few returns and random speeds: march the robot's centre along its
    heading in 0.1 mm steps over speed x horizon and find the first point where a return is within
    radius + margin; the price 1 - s / (speed x horizon) from that march agrees with the closed form
    to 2e-3 (the march's resolution)."""
    lidar, radius = cfg.lidar, cfg.robot.radius
    rw = _corridor_rw(coef=1.0, margin=0.15, horizon=1.2)
    ang = np.asarray(beam_angles(lidar), np.float64)
    rng = np.random.default_rng(5)
    reach = radius + 0.15
    nonzero = 0
    for _ in range(150):
        z = np.full(lidar.beam_count, lidar.max_range)
        beams = rng.choice(lidar.beam_count, size=rng.integers(1, 6), replace=False)
        z[beams] = rng.uniform(0.2, 2.0, beams.size)
        v = rng.uniform(0.0, 1.0)
        got = float(R.corridor_penalty(jnp.asarray(z[None], jnp.float32), jnp.asarray([v], jnp.float32),
                                       lidar, rw, radius)[0])
        pts = np.stack([z[beams] * np.cos(ang[beams]), z[beams] * np.sin(ang[beams])], -1)
        look = v * 1.2
        s = np.arange(0.0, look + 1e-4, 1e-4)
        d = np.sqrt((pts[None, :, 0] - s[:, None]) ** 2 + pts[None, :, 1] ** 2)  # (steps, points)
        within = np.any(d < reach, axis=1)
        want = -(1.0 - s[np.argmax(within)] / look) if within.any() and look > 0 else 0.0
        nonzero += want < 0
        assert got == pytest.approx(want, abs=2e-3), (z[beams], beams, v)
    assert nonzero > 30


def test_corridor_price_enters_the_env_reward():
    """One robot driving at an obstacle 0.5 m ahead: with the price on, its fourth step's reward is
    lower than without by exactly ``corridor_penalty`` of the scan it took and the speed it reached."""
    import jax
    from lstp_jax.env import NavEnv
    from lstp_jax.scenario import scene_from_dict
    base = preset("single-30").without_noise()
    rewards = []
    for coef in (0.0, 0.2):
        cfg = base.override(reward={"corridor_coef": coef})
        d = {"arena": [10, 10], "obstacles": [{"shape": "cylinder", "x": 1.0, "y": 0.0, "yaw": 0.0}],
             "agents": [{"x": 0.0, "y": 0.0, "yaw": 0.0, "goal": [0.0, 4.0]}]}
        env = NavEnv(cfg, scene_from_dict(d, cfg))
        state, _ = jax.jit(env.reset)(jax.random.PRNGKey(0))
        step = jax.jit(env.step_command)
        for k in range(4):  # up to speed
            state, _, r, _, info = step(jax.random.PRNGKey(k), state, jnp.array([[1.0, 0.0]]))
        assert not bool(info["collided"].any())
        rewards.append(float(r[0]))
        z, speed = state.frames[:, -1], state.vel[:, 0]
    want = float(R.corridor_penalty(z, speed, base.lidar, base.override(reward={"corridor_coef": 0.2}).reward,
                                    base.robot.radius)[0])
    assert want < 0.0
    assert rewards[1] - rewards[0] == pytest.approx(want, abs=1e-5)


def test_corridor_coef_flag_reaches_every_stage_and_refuses_bad_values():
    """``--corridor-coef`` sets the swept-corridor price in any calibration (off in all of them) and
    a negative or NaN weight is refused with the flag's name."""
    import dataclasses
    from lstp_jax.train import TrainConfig
    rw = lambda stage="single-30", **kw: dataclasses.replace(TrainConfig(), **kw).validate().env_config(stage).reward
    assert rw().corridor_coef == 0.0 and rw(reward_calibration="calibrated").corridor_coef == 0.0
    assert rw(corridor_coef=0.1).corridor_coef == 0.1 and rw("multi-10", corridor_coef=0.1).corridor_coef == 0.1
    assert rw(reward_calibration="calibrated", corridor_coef=0.1).r_collision == -10.0
    for bad in (-0.1, float("nan")):
        with pytest.raises(ValueError, match="--corridor-coef"):
            rw(corridor_coef=bad)


def test_time_price_on_every_step_but_arrival_and_collision(cfg):
    """``time_coef`` lowers every ordinary step's reward by exactly its value and leaves the arrival
    and collision steps alone; ``--time-coef`` reaches the stages, scales with --step-reward-hz and
    refuses a negative price by name; the paper's constants have none."""
    import dataclasses
    from lstp_jax.train import TrainConfig
    lidar = cfg.lidar
    rng = np.random.default_rng(2)
    z = jnp.asarray(rng.uniform(0.3, 4.0, (4, lidar.beam_count)), jnp.float32)
    w = jnp.asarray(rng.uniform(-1, 1, 4), jnp.float32)
    prev, now = jnp.asarray([3.0, 3.0, 3.0, 3.0]), jnp.asarray([2.9, 2.95, 3.0, 3.05])
    arrived = jnp.asarray([False, True, False, False])
    collided = jnp.asarray([False, False, True, False])
    timed = cfg.override(reward={"time_coef": 0.05}).reward
    diff = np.asarray(R.reward(prev, now, z, w, arrived, collided, lidar, timed)
                      - R.reward(prev, now, z, w, arrived, collided, lidar, cfg.reward))
    np.testing.assert_allclose(diff, [-0.05, 0.0, 0.0, -0.05], atol=1e-6)
    assert cfg.reward.time_coef == 0.0
    rw = lambda **kw: dataclasses.replace(TrainConfig(), **kw).validate().env_config("single-30").reward
    assert rw(time_coef=0.05).time_coef == 0.05 and rw().time_coef == 0.0
    assert rw(time_coef=0.05, step_reward_hz=60.0, control_hz=15.0).time_coef == pytest.approx(0.2)
    with pytest.raises(ValueError, match="--time-coef"):
        rw(time_coef=-0.01)


def test_goal_progress_on_distance_alone_makes_turning_in_place_free(cfg):
    """``--goal-progress distance``: a robot that turns in place at a fixed goal distance earns 0
    from the goal term, while the spec's ||[d, psi]|| charges w_goal (||[d, psi1]|| - ||[d, psi0]||)
    in closed form for turning away (and pays as much for turning back); the option reaches the
    stages, defaults to the spec's measure and refuses other values by name, as the config itself does
    (and an unknown HS normalisation)."""
    import dataclasses
    from lstp_jax.train import TrainConfig
    rng = np.random.default_rng(5)
    d = rng.uniform(0.5, 6.0, 64)
    psi0, psi1 = rng.uniform(-math.pi, math.pi, 64), rng.uniform(-math.pi, math.pi, 64)
    spec, dist = cfg.reward, cfg.override(reward={"progress": "distance"}).reward
    assert spec.progress == "distance_angle"
    term = lambda rw, a, b: rw.w_goal * (np.asarray(R.goal_measure(jnp.asarray(d), jnp.asarray(a), rw))  # noqa: E731
                                         - np.asarray(R.goal_measure(jnp.asarray(d), jnp.asarray(b), rw)))
    np.testing.assert_allclose(term(dist, psi0, psi1), 0.0, atol=1e-6)
    np.testing.assert_allclose(term(spec, psi0, psi1),
                               spec.w_goal * (np.hypot(d, psi0) - np.hypot(d, psi1)), rtol=1e-5, atol=1e-5)
    away = term(spec, np.zeros(64), np.full(64, math.pi / 2))  # a quarter turn away from the goal
    assert (away < 0).all()
    rw = lambda **kw: dataclasses.replace(TrainConfig(), **kw).validate().env_config("single-30").reward  # noqa: E731
    assert rw().progress == "distance_angle" and rw(goal_progress="distance").progress == "distance"
    assert rw(goal_progress="distance", reward_calibration="calibrated").r_collision == -10.0
    with pytest.raises(ValueError, match="--goal-progress"):
        rw(goal_progress="angle")
    with pytest.raises(ValueError, match="reward.progress"):  # the config itself refuses a measure it would not compute
        cfg.override(reward={"progress": "angle"})
    with pytest.raises(ValueError, match="reward.hs_normalisation"):
        cfg.override(reward={"hs_normalisation": "both"})


def _ttc_rw(coef=0.1, margin=0.1, horizon=1.0):
    return preset("multi-10").override(reward={"ttc_coef": coef, "ttc_margin": margin, "ttc_horizon": horizon}).reward


def test_ttc_price_closed_form(cfg):
    """Two robots head-on, 2 m apart, each at 1 m/s: their bodies (radius r) come within the 0.1 m
    margin after t = (2 - 2r - 0.1) / 2 s, so the price is 0.1 (1 - t) on both; moving apart, or
    passing 1 m abreast, nothing; already within the margin, the full price; one robot alone,
    nothing. The paper's constants have no such price."""
    r = cfg.robot.radius
    rw = _ttc_rw()
    pen = lambda pos, vel: np.asarray(R.ttc_penalty(jnp.asarray(pos, jnp.float32), jnp.asarray(vel, jnp.float32),
                                                    rw, r))
    t = (2.0 - 2 * r - 0.1) / 2.0
    np.testing.assert_allclose(pen([[0, 0], [2, 0]], [[1, 0], [-1, 0]]), [-0.1 * (1 - t)] * 2, atol=1e-6)
    np.testing.assert_allclose(pen([[0, 0], [2, 0]], [[-1, 0], [1, 0]]), [0.0, 0.0], atol=0)
    np.testing.assert_allclose(pen([[0, 0], [2, 1]], [[1, 0], [-1, 0]]), [0.0, 0.0], atol=0)
    np.testing.assert_allclose(pen([[0, 0], [2 * r + 0.05, 0]], [[0, 0], [0, 0]]), [-0.1, -0.1], atol=1e-6)
    np.testing.assert_allclose(pen([[0, 0]], [[1, 0]]), [0.0], atol=0)
    masked = R.ttc_penalty(jnp.asarray([[0, 0], [2, 0]], jnp.float32), jnp.asarray([[1, 0], [-1, 0]], jnp.float32),
                           rw, r, mask=jnp.array([True, False]))
    np.testing.assert_allclose(np.asarray(masked), [0.0, -0.1 * (1 - t)], atol=1e-6)
    assert preset("multi-10").reward.ttc_coef == 0.0


def test_ttc_price_against_a_brute_force_march(cfg):
    """Random groups of 2-6 robots with random velocities: march every pair's relative motion in
    0.2 ms steps over the horizon and take the first time a centre distance falls below
    2 r + margin; the price 1 - t / horizon of the nearest such robot agrees with the closed form
    to 1e-3 (the march's resolution), for every robot."""
    r = cfg.robot.radius
    rw = _ttc_rw(coef=1.0, margin=0.15, horizon=1.5)
    reach = 2 * r + 0.15
    rng = np.random.default_rng(11)
    ts = np.arange(0.0, 1.5 + 1e-4, 2e-4)
    nonzero = 0
    for _ in range(120):
        a = int(rng.integers(2, 7))
        pos = rng.uniform(-2.0, 2.0, (a, 2))
        vel = rng.uniform(-1.0, 1.0, (a, 2))
        got = np.asarray(R.ttc_penalty(jnp.asarray(pos, jnp.float32), jnp.asarray(vel, jnp.float32), rw, r))
        traj = pos[None] + ts[:, None, None] * vel[None]  # (T, A, 2)
        d = np.linalg.norm(traj[:, :, None, :] - traj[:, None, :, :], axis=-1)  # (T, A, A)
        d[:, np.arange(a), np.arange(a)] = np.inf
        for i in range(a):
            within = np.any(d[:, i, :] < reach, axis=1)
            want = -(1.0 - ts[np.argmax(within)] / 1.5) if within.any() else 0.0
            nonzero += want < 0
            assert got[i] == pytest.approx(want, abs=1e-3), (pos, vel, i)
    assert nonzero > 40


def test_ttc_price_enters_the_env_reward():
    """Two robots driving at each other (a 4 s horizon, as they are still speeding up): with the price
    on, a step's reward is lower than without by exactly ``ttc_penalty`` of the poses and world
    velocities the step ended at, for both."""
    import jax
    from lstp_jax.env import NavEnv, world_velocity
    from lstp_jax.scenario import scene_from_dict
    base = preset("multi-10").without_noise()
    rewards = []
    for coef in (0.0, 0.3):
        c = base.override(world={"num_agents": 2}, reward={"ttc_coef": coef, "ttc_horizon": 4.0})
        d = {"arena": [10, 10], "obstacles": [],
             "agents": [{"x": -1.5, "y": 0.0, "yaw": 0.0, "goal": [4.0, 0.0]},
                        {"x": 1.5, "y": 0.0, "yaw": math.pi, "goal": [-4.0, 0.0]}]}
        env = NavEnv(c, scene_from_dict(d, c))
        state, _ = jax.jit(env.reset)(jax.random.PRNGKey(0))
        step = jax.jit(env.step_command)
        for k in range(6):
            state, _, rew, _, info = step(jax.random.PRNGKey(k), state, jnp.array([[1.0, 0.0], [1.0, 0.0]]))
        assert not bool(info["collided"].any())
        rewards.append(np.asarray(rew))
    v_world = world_velocity(state.vel, jnp.zeros_like(state.yaw), state.yaw)
    priced = base.override(reward={"ttc_coef": 0.3, "ttc_horizon": 4.0}).reward
    want = np.asarray(R.ttc_penalty(state.pos, v_world, priced, base.robot.radius))
    assert (want < 0.0).all()
    np.testing.assert_allclose(rewards[1] - rewards[0], want, atol=1e-5)


def test_ttc_coef_flag_reaches_every_stage_and_refuses_bad_values():
    """``--ttc-coef`` sets the robot time-to-collision price in any calibration (off in all of them)
    and a negative or NaN weight is refused with the flag's name."""
    import dataclasses
    from lstp_jax.train import TrainConfig
    rw = lambda stage="multi-10", **kw: dataclasses.replace(TrainConfig(), **kw).validate().env_config(stage).reward
    assert rw().ttc_coef == 0.0 and rw(reward_calibration="calibrated").ttc_coef == 0.0
    assert rw(ttc_coef=0.1).ttc_coef == 0.1 and rw("multi-10-swap", ttc_coef=0.1).ttc_coef == 0.1
    for bad in (-0.1, float("nan")):
        with pytest.raises(ValueError, match="--ttc-coef"):
            rw(ttc_coef=bad)
    with pytest.raises(ValueError, match="ttc_horizon"):
        preset("multi-10").override(reward={"ttc_horizon": 0.0}).validate()
