"""The grid planner of lstp_jax.feasibility against closed-form cases."""
import math

import jax.numpy as jnp
import numpy as np
import pytest

from lstp_jax import feasibility as fz
from lstp_jax.config import preset
from lstp_jax.types import Obstacles

CFG = preset("single-30")
GROW = CFG.robot.radius + CFG.reward.collision_distance  # 0.19 m
RES = 0.02


def spheres(centres, radius=0.5):
    c = np.asarray(centres, np.float32).reshape(-1, 2)
    m = len(c)
    return Obstacles(shape=jnp.zeros(m, jnp.int32), pos=jnp.asarray(c), yaw=jnp.zeros(m),
                     half=jnp.zeros((m, 2)), radius=jnp.full(m, radius), valid=jnp.ones(m, bool))


def test_empty_world_gives_the_straight_line():
    obs = spheres([[100.0, 100.0]])  # far outside the grid
    starts, goals = np.array([[-3.0, 0.01], [-2.0, -2.0]]), np.array([[3.0, 0.01], [2.5, 1.0]])
    L = fz.shortest_paths(obs, starts, goals, CFG, RES)
    straight = np.linalg.norm(goals - starts, axis=1)
    assert L[0] == pytest.approx(straight[0], abs=2 * RES)
    assert straight[1] - 2 * RES <= L[1] <= 1.083 * straight[1] + 2 * RES


def test_detour_around_one_disk_matches_the_tangent_arc_length():
    # start and goal at distance d on either side of a disk of grown radius R: the shortest
    # path is two tangents and an arc, 2 sqrt(d^2 - R^2) + R (pi - 2 acos(R / d))
    d, r = 2.0, 0.5
    R = r + GROW
    exact = 2 * math.sqrt(d * d - R * R) + R * (math.pi - 2 * math.acos(R / d))
    L = fz.shortest_paths(spheres([[0.0, 0.0]], r), np.array([[-d, 0.0]]), np.array([[d, 0.0]]), CFG, RES)[0]
    assert exact - 2 * RES <= L <= 1.083 * exact + 2 * RES
    assert L > 2 * d + 0.1  # it did go around


@pytest.mark.parametrize("gap, feasible", [(0.30, False), (0.46, True)])
def test_ring_of_disks_blocks_exactly_when_the_gaps_are_narrower_than_the_robot(gap, feasible):
    # 12 disks (r 0.5) on a circle around the start; the robot (diameter 2 x 0.19 = 0.38 m with
    # the collision distance) passes a gap of 0.46 m and not one of 0.30 m
    n, r = 12, 0.5
    rc = (2 * r + gap) / (2 * math.sin(math.pi / n))
    th = 2 * math.pi * (np.arange(n) + 0.5) / n
    obs = spheres(np.stack([rc * np.cos(th), rc * np.sin(th)], 1), r)
    L = fz.shortest_paths(obs, np.array([[0.0, 0.0]]), np.array([[rc + 1.5, 0.0]]), CFG, RES)[0]
    assert np.isfinite(L) == feasible
    if feasible:
        assert L == pytest.approx(rc + 1.5, abs=3 * RES)  # straight out through the gap at angle 0


def test_grid_covers_every_footprint_with_a_free_border():
    xs, ys = fz.grid_axes(CFG, RES)
    # a capsule (3 m long) centred on the arena corner, at 45 degrees, still leaves the border free
    obs = Obstacles(shape=jnp.array([2]), pos=jnp.array([[4.0, 4.0]]), yaw=jnp.array([math.pi / 4]),
                    half=jnp.array([[1.0, 0.0]]), radius=jnp.array([0.5]), valid=jnp.array([True]))
    free = fz.free_mask(obs, xs, ys, GROW)
    assert free[0, :].all() and free[-1, :].all() and free[:, 0].all() and free[:, -1].all()
    assert not free.all()


def test_protocol_summary_and_records_split(tmp_path):
    plan = fz.protocol_paths("table1", episodes=6, seed=0, res=0.04, progress=False)
    assert len(plan["trials"]) == 6
    for t in plan["trials"]:
        if t["path_m"] is not None:
            assert t["path_m"] >= t["straight_m"] - 2 * 0.04
    # records of a pretend policy: success where feasible, collision where not
    recs = [{"episode": t["episode"], "agent": t["agent"],
             "outcome": "success" if t["path_m"] is not None else "collision"} for t in plan["trials"]]
    s = fz.summarize(plan, {"protocol": "table1", "results": [{"policy": "p", "seed": 0, "records": recs}]})
    row = s["policies"][0]
    n_feas = sum(t["path_m"] is not None for t in plan["trials"])
    assert s["feasible_pct"] == pytest.approx(100 * n_feas / 6)
    assert row["feasible_trials"] == n_feas and row["feasible_SR"] == (100.0 if n_feas else None)
    with pytest.raises(ValueError, match="protocol"):
        fz.summarize(plan, {"protocol": "table2", "results": []})
    # the plot draws the infeasible trials only, or nothing
    k = fz.plot_infeasible(plan, tmp_path / "bad.png")
    assert k == 6 - n_feas and (tmp_path / "bad.png").is_file() == (k > 0)
    with pytest.raises(ValueError, match="seed"):
        fz.summarize(plan, {"protocol": "table1", "results": [{"policy": "p", "seed": 3, "records": recs}]})


def test_cli_rejects_bad_input(tmp_path, capsys):
    assert fz.main(["--res", "0", "--no-progress"]) == 2
    assert fz.main(["--records", str(tmp_path / "missing.json"), "--no-progress"]) == 2
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert fz.main(["--records", str(bad), "--no-progress"]) == 2
    assert fz.main(["--protocol", "table1-orig", "--episodes", "2", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "no such file" in err and "not JSON" in err and "random layout" in err
