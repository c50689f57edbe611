"""Ray casting, signed distances, nearest points and clearance against independent numpy
references: a brute-force ray marcher (1 mm steps, then bisection) over point-in-footprint tests
written from the SPEC §4 shape definitions, and dense sampling of the footprint boundaries.

The references never call ``lstp_jax.geometry``; footprints are described here by their SPEC
shape name, centre and yaw, and only turned into ``Obstacles`` arrays for the code under test.
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lstp_jax import geometry
from lstp_jax.config import SHAPES, WorldConfig
from lstp_jax.geometry import (clearance, footprint_sdf, lidar_scan, nearest_point, ray_disks,
                               ray_obstacles)
from lstp_jax.types import WALL_SHAPE_ID, Obstacles

W = WorldConfig()
MAX_RANGE = 4.0
ROBOT_R = 0.18
TOL = 1e-3
STEP = 1e-3  # ray-marcher step, m
KINDS = ("sphere", "cube", "capsule", "cylinder", "wall")
WALL_HALF = (1.5, 0.05)  # a thin box, like a boundary wall
BEAMS = np.linspace(-np.pi / 2, np.pi / 2, 130).astype(np.float32)


# -- independent numpy reference -------------------------------------------------------------

def geom(kind):
    """SPEC §4 footprint of a shape name: ("circle", r) | ("box", hx, hy) | ("stadium", a, r)."""
    if kind == "sphere":
        return ("circle", W.sphere_radius)
    if kind == "cylinder":
        return ("circle", W.cylinder_radius)
    if kind == "cube":
        return ("box", W.cube_size / 2, W.cube_size / 2)
    if kind == "capsule":
        return ("stadium", W.capsule_length / 2, W.capsule_radius)
    if kind == "wall":
        return ("box",) + WALL_HALF
    raise ValueError(kind)


def bound_radius(kind):
    g = geom(kind)
    return g[1] if g[0] == "circle" else (np.hypot(g[1], g[2]) if g[0] == "box" else g[1] + g[2])


def local_extent(kind):
    """Half-extents of the footprint's bounding box in its own frame."""
    g = geom(kind)
    return (g[1], g[1]) if g[0] == "circle" else ((g[1], g[2]) if g[0] == "box" else (g[1] + g[2], g[2]))


def around(rng, kind, c, yaw, n, pad):
    """n points uniform in the footprint's bounding box grown by ``pad`` (world frame)."""
    ex, ey = local_extent(kind)
    u = rng.uniform(-1, 1, (n, 2)) * [ex + pad, ey + pad]
    cy, sy = np.cos(yaw), np.sin(yaw)
    return np.stack([cy * u[:, 0] - sy * u[:, 1], sy * u[:, 0] + cy * u[:, 1]], -1) + c


def to_local(pts, c, yaw):
    d = pts - c
    cy, sy = np.cos(yaw), np.sin(yaw)
    return cy * d[..., 0] + sy * d[..., 1], -sy * d[..., 0] + cy * d[..., 1]


def np_inside(kind, pts, c, yaw):
    """Point-in-footprint (closed set); pts (..., 2), c (..., 2) and yaw (...) broadcast."""
    x, y = to_local(pts, c, yaw)
    g = geom(kind)
    if g[0] == "circle":
        return x * x + y * y <= g[1] ** 2
    if g[0] == "box":
        return (np.abs(x) <= g[1]) & (np.abs(y) <= g[2])
    a, r = g[1], g[2]
    xs = np.clip(x, -a, a)  # nearest point of the stadium's core segment
    return (x - xs) ** 2 + y * y <= r * r


def np_boundary(kind, c, yaw, spacing=5e-4):
    """Dense samples (P, 2) of the footprint boundary in the world frame."""
    g = geom(kind)
    if g[0] == "circle":
        th = np.linspace(0, 2 * np.pi, int(np.ceil(2 * np.pi * g[1] / spacing)), endpoint=False)
        loc = g[1] * np.stack([np.cos(th), np.sin(th)], -1)
    elif g[0] == "box":
        hx, hy = g[1], g[2]
        sx = np.linspace(-hx, hx, int(np.ceil(2 * hx / spacing)) + 1)
        sy = np.linspace(-hy, hy, int(np.ceil(2 * hy / spacing)) + 1)
        loc = np.concatenate([np.stack([sx, np.full_like(sx, hy)], -1), np.stack([sx, np.full_like(sx, -hy)], -1),
                              np.stack([np.full_like(sy, hx), sy], -1), np.stack([np.full_like(sy, -hx), sy], -1)])
    else:
        a, r = g[1], g[2]
        sx = np.linspace(-a, a, int(np.ceil(2 * a / spacing)) + 1)
        th = np.linspace(-np.pi / 2, np.pi / 2, int(np.ceil(np.pi * r / spacing)) + 1)
        cap = r * np.stack([np.cos(th), np.sin(th)], -1)
        loc = np.concatenate([np.stack([sx, np.full_like(sx, r)], -1), np.stack([sx, np.full_like(sx, -r)], -1),
                              cap + [a, 0.0], -cap - [a, 0.0]])
    cy, sy = np.cos(yaw), np.sin(yaw)
    return np.stack([cy * loc[:, 0] - sy * loc[:, 1], sy * loc[:, 0] + cy * loc[:, 1]], -1) + c


def np_signed_distance(kind, c, yaw, pts):
    """Signed distance by brute force: nearest dense boundary sample, negative inside."""
    bnd = np_boundary(kind, c, yaw)
    d = np.min(np.linalg.norm(pts[:, None, :] - bnd[None], axis=-1), axis=1)
    return np.where(np_inside(kind, pts, c, yaw), -d, d)


def np_march(origins, dirs, inside_fn, max_t, step=STEP, chunk=256):
    """First t at which origin + t dir is inside (``inside_fn(pts (R, T, 2), sel) -> (R, T)``):
    fixed steps of ``step`` m, then 40 bisections; +inf when nothing is hit up to ``max_t``."""
    n = len(origins)
    t_hit = np.full(n, np.inf)
    ts = np.arange(0.0, max_t + step, step)
    for k0 in range(0, len(ts), chunk):
        sel = np.nonzero(np.isinf(t_hit))[0]
        if len(sel) == 0:
            break
        tt = ts[k0:k0 + chunk]
        ins = inside_fn(origins[sel, None] + tt[None, :, None] * dirs[sel, None], sel)
        hit = ins.any(1)
        if not hit.any():
            continue
        sel, first = sel[hit], ins[hit].argmax(1)
        hi = tt[first]
        lo = np.where(k0 + first > 0, hi - step, hi)
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            m_in = inside_fn((origins[sel] + mid[:, None] * dirs[sel])[:, None], sel)[:, 0]
            hi, lo = np.where(m_in, mid, hi), np.where(m_in, lo, mid)
        t_hit[sel] = hi
    return t_hit


def grazes_corner(origins, dirs, fps, eps=2e-3):
    """Rays passing within ``eps`` of a box corner (the marcher can miss such thin chords).

    ``fps``: (kind, centre, yaw) triples; centre (2,) or (R, 2) and yaw () or (R,) per ray."""
    out = np.zeros(len(origins), bool)
    for kind, c, yaw in fps:
        g = geom(kind)
        if g[0] != "box":
            continue
        cy, sy = np.cos(yaw), np.sin(yaw)
        for qx, qy in ((g[1], g[2]), (g[1], -g[2]), (-g[1], g[2]), (-g[1], -g[2])):
            q = np.asarray(c) + np.stack([cy * qx - sy * qy, sy * qx + cy * qy], -1)
            d = q - origins
            along = np.sum(d * dirs, -1)
            perp = np.abs(d[..., 0] * dirs[:, 1] - d[..., 1] * dirs[:, 0])
            out |= (along > -eps) & (perp < eps)
    return out


def obstacles_of(fps, pad=0):
    """``Obstacles`` arrays (shape table of SPEC §4) for a list of (kind, centre, yaw)."""
    half, rad, shape = [], [], []
    for kind, _, _ in fps:
        g = geom(kind)
        if g[0] == "circle":
            half.append((0.0, 0.0)), rad.append(g[1])
        elif g[0] == "box":
            half.append((g[1], g[2])), rad.append(0.0)
        else:
            half.append((g[1], 0.0)), rad.append(g[2])
        shape.append(SHAPES.index(kind) if kind in SHAPES else WALL_SHAPE_ID)
    n = len(fps)
    pos = [tuple(c) for _, c, _ in fps] + [(0.0, 0.0)] * pad
    return Obstacles(shape=jnp.asarray(shape + [0] * pad, jnp.int32), pos=jnp.asarray(pos, jnp.float32),
                     yaw=jnp.asarray([y for _, _, y in fps] + [0.0] * pad, jnp.float32),
                     half=jnp.asarray(half + [(0.5, 0.5)] * pad, jnp.float32),
                     radius=jnp.asarray(rad + [0.5] * pad, jnp.float32),
                     valid=jnp.asarray([True] * n + [False] * pad))


def random_scene(rng, n_fp, n_rob, arena, margin=0.02):
    """Random footprints of every kind and robots whose disks are clear of them and each other."""
    fps = [(KINDS[rng.integers(len(KINDS))], rng.uniform(-arena / 2, arena / 2, 2), rng.uniform(0, np.pi))
           for _ in range(n_fp)]
    robots = []
    while len(robots) < n_rob:
        p = rng.uniform(-arena / 2, arena / 2, 2)
        if any(np_inside(k, p[None], c, y)[0] for k, c, y in fps):
            continue
        if min(np_signed_distance(k, c, y, p[None])[0] for k, c, y in fps) < ROBOT_R + margin:
            continue
        if all(np.linalg.norm(p - q) > 2 * ROBOT_R + margin for q in robots):
            robots.append(p)
    return fps, np.array(robots)


def scene_inside_fn(fps, disks, owner):
    """Union of footprints and disks (centre, radius); disks[j] is invisible to beams of owner j."""
    def fn(pts, sel):
        ins = np.zeros(pts.shape[:-1], bool)
        for kind, c, yaw in fps:
            ins |= np_inside(kind, pts, c, yaw)
        for j, (c, r) in enumerate(disks):
            if r <= 0:  # not visible
                continue
            mine = (owner[sel] == j)[:, None]
            ins |= ~mine & (np.sum((pts - c) ** 2, -1) <= r * r)
        return ins
    return fn


# -- single footprints: >= 1000 random beams per shape ----------------------------------------

N_BEAMS = 1100


def random_beams(rng, kind, n):
    """Footprints with random centre/yaw and beams from outside them, mostly aimed at them."""
    c = rng.uniform(-3, 3, (n, 2))
    yaw = rng.uniform(-np.pi, np.pi, n)
    rb = bound_radius(kind)
    origins = np.zeros((n, 2))
    todo = np.arange(n)
    while len(todo):  # origins outside: 1/4 of them within 5 cm of the surface
        k = len(todo)
        near = rng.uniform(size=k) < 0.25
        rad = np.where(near, rb + 0.05, rb + MAX_RANGE)
        o = c[todo] + rng.uniform(-1, 1, (k, 2)) * rad[:, None]
        ok = ~np_inside(kind, o, c[todo], yaw[todo])
        origins[todo[ok]] = o[ok]
        todo = todo[~ok]
    ex, ey = local_extent(kind)
    u = rng.uniform(-1, 1, (n, 2)) * [ex + 0.1, ey + 0.1]
    target = c + np.stack([np.cos(yaw) * u[:, 0] - np.sin(yaw) * u[:, 1],
                           np.sin(yaw) * u[:, 0] + np.cos(yaw) * u[:, 1]], -1)
    d = target - origins
    ang = np.where(rng.uniform(size=n) < 0.8, np.arctan2(d[:, 1], d[:, 0]), rng.uniform(-np.pi, np.pi, n))
    return c, yaw, origins, np.stack([np.cos(ang), np.sin(ang)], -1)


@pytest.fixture(scope="module")
def cast_one():
    """Each beam against its own single footprint (vmapped ray_obstacles, compiled once)."""
    return jax.jit(jax.vmap(lambda o, d, obs: ray_obstacles(o, d[None], obs)[0]))


@pytest.mark.parametrize("kind", KINDS)
def test_ray_obstacles_vs_marcher(kind, cast_one):
    rng = np.random.default_rng(KINDS.index(kind))
    c, yaw, origins, dirs = random_beams(rng, kind, N_BEAMS)
    obs = obstacles_of([(kind, c[i], yaw[i]) for i in range(N_BEAMS)])
    obs = jax.tree.map(lambda a: a[:, None], obs)  # (R, 1): one footprint per beam
    got = np.asarray(cast_one(jnp.asarray(origins, jnp.float32), jnp.asarray(dirs, jnp.float32), obs))
    ref = np_march(origins, dirs, lambda p, s: np_inside(kind, p, c[s, None], yaw[s, None]), MAX_RANGE + 0.01)
    keep = ~grazes_corner(origins, dirs, [(kind, c, yaw)])
    assert keep.sum() >= 1000
    hit = np.isfinite(ref) & keep
    assert 0.35 * N_BEAMS < hit.sum() < N_BEAMS  # both hits and misses are exercised
    np.testing.assert_array_less(np.abs(got[hit] - ref[hit]), TOL)
    miss = np.isinf(ref) & keep
    assert (got[miss] > MAX_RANGE).all()  # no hit within range (_BIG when none at all)


def test_ray_obstacles_origin_inside_and_padding():
    fps = [("cube", np.array([0.0, 0.0]), 0.3), ("capsule", np.array([3.0, 0.0]), 1.0)]
    obs = obstacles_of(fps, pad=2)
    dirs = jnp.asarray(np.stack([np.cos(BEAMS), np.sin(BEAMS)], -1))
    ray_obstacles = jax.jit(geometry.ray_obstacles)
    for inside in ([0.2, 0.1], [3.9, 0.6 * np.sin(1.0)], [3.0, 0.49]):
        assert np.all(np.asarray(ray_obstacles(jnp.asarray(inside, jnp.float32), dirs, obs)) == 0.0)
    # padding slots (valid False) are invisible even where their geometry would be hit
    only_pad = obstacles_of([("cube", np.array([-50.0, -50.0]), 0.0)], pad=3)
    assert np.all(np.asarray(ray_obstacles(jnp.zeros(2), dirs, only_pad)) >= 1e8)


def test_ray_obstacles_many_footprints_scan_path():
    """More footprints than are unrolled (lax.scan path) give the same first hits."""
    rng = np.random.default_rng(7)
    fps = [(KINDS[i % 5], rng.uniform(-6, 6, 2), rng.uniform(0, np.pi)) for i in range(66)]
    obs = obstacles_of(fps)
    half1, half2 = obstacles_of(fps[:33]), obstacles_of(fps[33:])
    cast = jax.jit(ray_obstacles)
    dirs = jnp.asarray(np.stack([np.cos(BEAMS * 2), np.sin(BEAMS * 2)], -1))
    for o in rng.uniform(-6, 6, (3, 2)):
        o = jnp.asarray(o, jnp.float32)
        full = np.asarray(cast(o, dirs, obs))
        split = np.minimum(np.asarray(cast(o, dirs, half1)), np.asarray(cast(o, dirs, half2)))
        np.testing.assert_allclose(full, split, atol=1e-5)


def test_ray_disks_vs_marcher():
    rng = np.random.default_rng(11)
    cen = rng.uniform(-3, 3, (12, 2))
    rad = 0.3
    mask = np.arange(12) % 4 != 0
    fn = jax.jit(lambda o, d: ray_disks(o, d, jnp.asarray(cen, jnp.float32), rad, jnp.asarray(mask)))
    origins, dirs, got = [], [], []
    while len(origins) < 1000:
        o = rng.uniform(-4, 4, 2)
        if (np.linalg.norm(cen[mask] - o, axis=-1) <= rad + 1e-3).any():
            continue
        ang = rng.uniform(-np.pi, np.pi, 100)
        d = np.stack([np.cos(ang), np.sin(ang)], -1)
        origins += [o] * 100
        dirs.append(d)
        got.append(np.asarray(fn(jnp.asarray(o, jnp.float32), jnp.asarray(d, jnp.float32))))
    origins, dirs, got = np.array(origins), np.concatenate(dirs), np.concatenate(got)
    vis = cen[mask]
    ref = np_march(origins, dirs, lambda p, s: (np.sum((p[..., None, :] - vis) ** 2, -1) <= rad * rad).any(-1),
                   MAX_RANGE)
    hit = np.isfinite(ref)
    assert 100 < hit.sum() < len(ref)
    np.testing.assert_array_less(np.abs(got[hit] - ref[hit]), TOL)
    assert (got[~hit & (got < 1e8)] > MAX_RANGE - TOL).all()
    # origin inside a masked-in disk reads 0; inside a masked-out one it does not
    d0 = jnp.asarray(dirs[:130], jnp.float32)
    assert np.all(np.asarray(fn(jnp.asarray(cen[1], jnp.float32), d0)) == 0.0)
    assert np.all(np.asarray(fn(jnp.asarray(cen[0], jnp.float32), d0)) > 0.0)


# -- full LiDAR scans: several robots, footprints of every kind, own body excluded -----------

@pytest.fixture(scope="module")
def scan_fn():
    return jax.jit(lambda p, y, o, vis: lidar_scan(p, y, o, jnp.asarray(BEAMS), MAX_RANGE, ROBOT_R, vis))


@pytest.mark.parametrize("seed", [0, 1])
def test_lidar_scan_vs_marcher(seed, scan_fn):
    rng = np.random.default_rng(100 + seed)
    fps, robots = random_scene(rng, 14, 6, arena=8.0)
    yaw = rng.uniform(-np.pi, np.pi, len(robots))
    visible = np.ones(len(robots), bool)
    visible[seed] = False  # one robot others cannot see
    z = np.asarray(scan_fn(jnp.asarray(robots, jnp.float32), jnp.asarray(yaw, jnp.float32), obstacles_of(fps, pad=2),
                           jnp.asarray(visible)))
    assert z.shape == (len(robots), len(BEAMS))
    ang = (yaw[:, None] + BEAMS[None].astype(np.float64)).reshape(-1)
    dirs = np.stack([np.cos(ang), np.sin(ang)], -1)
    origins = np.repeat(robots, len(BEAMS), axis=0)
    owner = np.repeat(np.arange(len(robots)), len(BEAMS))
    disks = [(robots[j], ROBOT_R if visible[j] else -1.0) for j in range(len(robots))]
    ref = np_march(origins, dirs, scene_inside_fn(fps, disks, owner), MAX_RANGE + 0.01)
    keep = ~grazes_corner(origins, dirs, fps)
    got = z.reshape(-1)
    err = np.abs(got - np.minimum(ref, MAX_RANGE))[keep]
    assert keep.mean() > 0.97 and err.max() <= TOL, err.max()
    # beams that start inside nothing and hit nothing read exactly max range
    far = np.isinf(ref)
    assert far.sum() > 20
    assert (got[far] == MAX_RANGE).all()
    assert (got >= 0).all() and (got <= MAX_RANGE).all()


def test_lidar_scan_inside_and_empty(scan_fn):
    fps = [("capsule", np.array([0.0, 0.0]), 0.4), ("sphere", np.array([2.5, 2.5]), 0.0)]
    robots = np.array([[0.3, 0.1], [-3.0, -3.0], [2.6, 2.4], [-3.0, 3.0], [-2.9, 3.1], [3.5, -3.5]], np.float32)
    z = np.asarray(scan_fn(jnp.asarray(robots), jnp.zeros(6), obstacles_of(fps, pad=14), jnp.ones(6, bool)))
    assert (z[0] == 0).all() and (z[2] == 0).all()  # origin inside a footprint
    assert (z[3] == 0).all() and (z[4] == 0).all()  # origin inside another robot's disk
    assert (z[1] > 0).any()
    # no obstacles (only padding) and one lone robot: every beam reads exactly max range
    empty = obstacles_of([("cube", np.array([0.0, 0.0]), 0.0)], pad=15)
    empty = empty.replace(valid=jnp.zeros(16, bool))
    far = np.array([[0, 0], [20, 20], [-20, 20], [20, -20], [-20, -20], [40, 0]], np.float32)
    z = np.asarray(scan_fn(jnp.asarray(far), jnp.ones(6), empty, jnp.ones(6, bool)))
    assert (z == MAX_RANGE).all()


def test_broad_phase_equals_full_cast():
    """broad_phase_k = k equals the full cast for every robot whose (k+1)-th nearest footprint
    lies beyond max range (its rays cannot reach any footprint it leaves out)."""
    rng = np.random.default_rng(5)
    k = 4
    full = jax.jit(lambda p, y, o: lidar_scan(p, y, o, jnp.asarray(BEAMS), MAX_RANGE, ROBOT_R))
    bp = jax.jit(lambda p, y, o: lidar_scan(p, y, o, jnp.asarray(BEAMS), MAX_RANGE, ROBOT_R, broad_phase_k=k))
    checked = 0
    for _ in range(4):
        fps, robots = random_scene(rng, 16, 8, arena=24.0)
        yaw = rng.uniform(-np.pi, np.pi, len(robots))
        obs = obstacles_of(fps)
        args = (jnp.asarray(robots, jnp.float32), jnp.asarray(yaw, jnp.float32), obs)
        zf, zb = np.asarray(full(*args)), np.asarray(bp(*args))
        sdf = np.stack([np_signed_distance(kd, c, y, robots) for kd, c, y in fps], -1)  # (A, M)
        ok = np.sort(sdf, axis=-1)[:, k] > MAX_RANGE + 0.01
        np.testing.assert_allclose(zb[ok], zf[ok], atol=1e-5)
        checked += ok.sum()
        assert (zb[ok] < MAX_RANGE).any()  # the kept footprints are actually seen
    assert checked >= 10


# -- signed distance, nearest point, clearance -----------------------------------------------

@pytest.mark.parametrize("kind", KINDS)
def test_footprint_sdf_and_nearest_point(kind):
    rng = np.random.default_rng(50 + KINDS.index(kind))
    c, yaw = rng.uniform(-2, 2, 2), rng.uniform(0, np.pi)
    pts = np.concatenate([around(rng, kind, c, yaw, 200, 0.05), around(rng, kind, c, yaw, 200, 1.0)])
    obs = obstacles_of([(kind, c, yaw)], pad=1)
    sdf = np.asarray(footprint_sdf(jnp.asarray(pts, jnp.float32), obs))
    ref = np_signed_distance(kind, c, yaw, pts)
    ins = np_inside(kind, pts, c, yaw)
    assert 40 < ins.sum() < 360
    np.testing.assert_array_less(np.abs(sdf[:, 0] - ref), TOL)
    assert ((sdf[:, 0] < 0) == ins).all()  # the sign says inside / outside
    assert (sdf[:, 1] >= 1e8).all()  # padding
    # nearest point: on the boundary, and the closest sampled boundary point's distance
    q = np.asarray(nearest_point(jnp.asarray(pts, jnp.float32), obs))[:, 0]
    out = ~ins
    bnd = np_boundary(kind, c, yaw)
    on_bnd = np.min(np.linalg.norm(q[out][:, None] - bnd[None], axis=-1), axis=1)
    np.testing.assert_array_less(on_bnd, TOL)
    np.testing.assert_array_less(np.abs(np.linalg.norm(q[out] - pts[out], axis=-1) - ref[out]), TOL)
    np.testing.assert_allclose(q[ins], pts[ins], atol=1e-6)  # inside: the point itself


def test_clearance_vs_brute_force():
    rng = np.random.default_rng(9)
    fps = [(KINDS[i % 5], rng.uniform(-4, 4, 2), rng.uniform(0, np.pi)) for i in range(8)]
    pos = rng.uniform(-4, 4, (12, 2))
    c_obs, c_rob = clearance(jnp.asarray(pos, jnp.float32), obstacles_of(fps, pad=3), ROBOT_R)
    sd = np.stack([np_signed_distance(k, c, y, pos) for k, c, y in fps], -1)
    np.testing.assert_array_less(np.abs(np.asarray(c_obs) - (sd.min(-1) - ROBOT_R)), TOL)
    dd = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
    dd[np.eye(12, dtype=bool)] = np.inf
    np.testing.assert_allclose(np.asarray(c_rob), dd.min(-1) - 2 * ROBOT_R, atol=1e-5)
    assert (np.asarray(c_obs) < 0).any() and (np.asarray(c_obs) > 0).any()
