import dataclasses
import json
import math
import types
import typing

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
    ("reward", "pass_width", -0.5, "reward.pass_width"),
    ("reward", "corridor_horizon", 0.0, "reward.corridor_horizon"),
    ("reward", "corridor_margin", -0.1, "reward.corridor_margin"),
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


def _conforms(value, hint) -> bool:
    """Is ``value`` an instance of the annotation ``hint`` (Literal, unions, tuple[...], builtins)?"""
    origin = typing.get_origin(hint)
    if hint is typing.Any:
        return False
    if origin is typing.Literal:
        return value in typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return any(_conforms(value, h) for h in typing.get_args(hint))
    if hint is type(None):
        return value is None
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, tuple):
            return False
        if len(args) == 2 and args[1] is Ellipsis:
            return all(_conforms(v, args[0]) for v in value)
        return len(args) == len(value) and all(_conforms(v, a) for v, a in zip(value, args))
    if origin in (dict, list):
        return isinstance(value, origin)
    if hint is float:  # an int default in a float field would make a flag parse as int
        return isinstance(value, float)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    return isinstance(value, origin or hint)


def typing_problems(cls, prefix: str = "") -> list[str]:
    """Fields of the dataclass ``cls`` (recursing into nested config dataclasses) whose
    annotation is missing or ``Any``, that have no default, or whose default is not an
    instance of the annotation."""
    out = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        hint = hints.get(f.name)
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            out.append(f"{prefix}{f.name}: no default")
            continue
        if hint is None or hint is typing.Any:
            out.append(f"{prefix}{f.name}: not annotated, or Any")
            continue
        if not _conforms(default, hint):
            out.append(f"{prefix}{f.name}: default {default!r} is not a {hint}")
        if dataclasses.is_dataclass(default):
            out += typing_problems(type(default), f"{prefix}{f.name}.")
    return out


@pytest.mark.parametrize("cls", ["Config", "PPOConfig", "OrcaConfig", "TrainConfig"])
def test_every_field_is_typed(cls):
    from lstp_jax.orca import OrcaConfig
    from lstp_jax.ppo import PPOConfig
    from lstp_jax.train import TrainConfig
    c = {"Config": Config, "PPOConfig": PPOConfig, "OrcaConfig": OrcaConfig, "TrainConfig": TrainConfig}[cls]
    assert typing_problems(c) == []
    assert len(dataclasses.fields(c)) > 3


def test_typing_check_catches_bad_fields():
    @dataclasses.dataclass(frozen=True)
    class Inner:
        ok: tuple[float, float] = (1.0, 2.0)
        bad_tuple: tuple[float, ...] = (1.0, "x")

    @dataclasses.dataclass(frozen=True)
    class Outer:
        a: float = 1  # int default in a float field
        b: typing.Any = 0
        c: typing.Literal["x", "y"] = "z"
        d: int = True
        e: int | None = None
        inner: Inner = dataclasses.field(default_factory=Inner)

    assert typing_problems(Outer) == [
        "a: default 1 is not a <class 'float'>", "b: not annotated, or Any",
        "c: default 'z' is not a typing.Literal['x', 'y']", "d: default True is not a <class 'int'>",
        "inner.bad_tuple: default (1.0, 'x') is not a tuple[float, ...]"]
