import dataclasses
import json
import math

import pytest

from lstp_jax.config import Config, preset


def test_presets_have_spec_values():
    s5, s30, m10 = preset("single-5"), preset("single-30"), preset("multi-10")
    assert (s5.world.arena, s5.world.num_agents, s5.world.num_obstacles) == ((8.0, 8.0), 1, 5)
    assert (s30.world.arena, s30.world.num_agents, s30.world.num_obstacles) == ((8.0, 8.0), 1, 30)
    assert (m10.world.arena, m10.world.num_agents, m10.world.num_obstacles) == ((10.0, 10.0), 10, 35)
    c = m10
    assert c.robot.radius == 0.18 and c.robot.v_max == 1.0 and c.robot.w_max == pytest.approx(math.pi)
    assert c.robot.dt == pytest.approx(1 / 60)
    assert c.lidar.beam_count == 130 and c.lidar.fov == pytest.approx(math.pi) and c.lidar.max_range == 4.0
    assert c.lidar.noise_std == 0.01 and c.lidar.noise_clip == 0.01 and c.lidar.dropout == 0.0
    assert c.lidar.frames == 5
    assert c.dynamics.wheel_separation == 0.16
    assert c.reward.arrival_radius == 0.1 and c.reward.r_arrival == 2.0 and c.reward.w_goal == 3.5
    assert c.reward.r_collision == -2.0 and c.reward.collision_distance == 0.01
    assert c.reward.hs_coef == 0.05 and c.reward.hs_tau == 0.125 and c.reward.hs_sigma == 0.1
    assert c.reward.hs_weight_sum == 0.5 and c.reward.proximity_coef == 0.03
    assert c.replay.buffer_len == 300 and c.replay.max_collisions == 3 and c.replay.on_arrival == "new_goal"
    assert c.episode.max_steps == 2500
    assert c.world.start_clearance == 0.3 and c.world.start_separation == 1.0
    assert c.world.min_goal_distance == 3.0


def test_unknown_preset():
    with pytest.raises(ValueError, match="unknown preset"):
        preset("single-7")


@pytest.mark.parametrize("group,field,value,msg", [
    ("robot", "radius", -0.1, "robot.radius"),
    ("lidar", "beam_count", 0, "lidar.beam_count"),
    ("world", "num_agents", 500, "world.num_agents"),
    ("world", "shapes", ("sphere", "pyramid"), "world.shapes"),
    ("lidar", "dropout", 1.5, "lidar.dropout"),
    ("reward", "obstacle_reward", "fancy", "reward.obstacle_reward"),
    ("robot", "dt", float("nan"), "robot.dt"),
])
def test_invalid_values_name_the_field(group, field, value, msg):
    with pytest.raises(ValueError, match=msg.replace(".", r"\.")):
        preset("multi-10").override(**{group: {field: value}})


def test_unknown_field_rejected():
    with pytest.raises(ValueError, match="unknown field"):
        preset("single-5").override(robot={"wheels": 3})


def test_without_noise_and_round_trip():
    c = preset("multi-10")
    q = c.without_noise()
    assert q.lidar.noise_std == 0 and q.lidar.dropout == 0 and q.dynamics.slip_std == 0
    assert q.dynamics.lateral_slip_std == 0
    assert q.world == c.world and q.reward == c.reward
    d = json.loads(c.to_json())
    assert Config.from_dict(d) == c
    hash(c)  # configs are hashable (static under jit)


def test_every_field_is_typed():
    for sub in dataclasses.fields(Config):
        if sub.name == "name":
            continue
        for f in dataclasses.fields(getattr(Config(), sub.name)):
            assert f.type is not None and f.type != "", f.name
