"""Tests of lstp_jax.orca (SPEC §9): NH-ORCA.

* Holonomic agent lines and RVO2's linear programs against the C++ RVO2 library (``pyrvo``) on
  random problems, LP3 (infeasible) problems included, plus an exact float64 check of the same
  code against a sequential float64 port of RVO2's LP semantics.
* Static-obstacle lines: circles against RVO2's line for a static agent (full responsibility),
  boxes / stadiums / circles against a brute-force velocity obstacle.
* The trackable-velocity set against a simulation of the tracking manoeuvre; the controller.
* Closed loop: an 8-robot circle swap (own exact unicycle integrator, and ``NavEnv`` when it has
  ``step_command``), and goals behind a circle and behind a box.

Ill-conditioned cases excluded from the 1e-4 comparison of *velocities* with RVO2 (counted
and printed, ``-s``), decided without our code: a sequential port of RVO2's LP semantics below
is run in float64 (the exact solution) and in float32 on RVO2's lines and on ours (which agree
to ~1e-6). A case is ill-conditioned when RVO2's result or either float32 evaluation is more
than 2e-5 away from the exact solution, i.e. float32 rounding alone moves the optimum by a
good part of the tolerance. All are LP3 cases whose optimum lies where a line nearly tangent to
the speed circle meets it: the discriminant dot^2 + r^2 - |p|^2 cancels for the far-away points
of collision-case lines (|p| ~ r / time_step) and its square root amplifies the rounding to
~1e-3. They must still agree with the exact solution within 5e-3, and at most 3% may be
excluded. No line (point or direction) is excluded.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lstp_jax import orca
from lstp_jax.orca import OrcaConfig
from lstp_jax.types import Obstacles

try:  # the C++ RVO2 library: only the comparisons against it need it
    import pyrvo
except ImportError:
    pyrvo = None
needs_rvo2 = pytest.mark.skipif(pyrvo is None, reason="needs the RVO2 bindings (pip install pyrvo)")

DT = 1.0 / 60.0
R_ROBOT = 0.18
V_MAX = 1.0
W_MAX = math.pi


# ------------------------------------------------------------------------------------------
# reference: a sequential float64 port of RVO2's LP semantics (for conditioning and x64 checks)

def _det(a, b):
    return a[0] * b[1] - a[1] * b[0]


def _ref_lp1(P, D, no, radius, opt, dopt):
    dp = P[no] @ D[no]
    disc = dp * dp + radius * radius - P[no] @ P[no]
    if disc < 0:
        return None
    sq = np.sqrt(disc)
    tl, tr = -dp - sq, -dp + sq
    for i in range(no):
        den = _det(D[no], D[i])
        num = _det(D[i], P[no] - P[i])
        if abs(den) <= orca.RVO_EPSILON:
            if num < 0:
                return None
            continue
        if den >= 0:
            tr = min(tr, num / den)
        else:
            tl = max(tl, num / den)
        if tl > tr:
            return None
    if dopt:
        return P[no] + (tr if opt @ D[no] > 0 else tl) * D[no]
    t = D[no] @ (opt - P[no])
    return P[no] + min(max(t, tl), tr) * D[no]


def _ref_lp2(P, D, radius, opt, dopt):
    if dopt:
        res = opt * radius
    elif opt @ opt > radius * radius:
        res = opt / np.linalg.norm(opt) * radius
    else:
        res = opt.copy()
    for i in range(len(P)):
        if _det(D[i], P[i] - res) > 0:
            new = _ref_lp1(P, D, i, radius, opt, dopt)
            if new is None:
                return i, res
            res = new
    return len(P), res


def ref_orca_lp(points, dirs, radius, pref, dtype=np.float64):
    """RVO2's LP2 + LP3 (no obstacle lines), sequentially, in ``dtype``. Returns (v, fail)."""
    P = [np.asarray(p, dtype) for p in points]
    D = [np.asarray(d, dtype) for d in dirs]
    radius = dtype(radius)
    fail, res = _ref_lp2(P, D, radius, np.asarray(pref, dtype), False)
    dist = dtype(0.0)
    for i in range(fail, len(P)):
        if _det(D[i], P[i] - res) > dist:
            PP, DD = [], []
            for j in range(i):
                dt = _det(D[i], D[j])
                if abs(dt) <= orca.RVO_EPSILON:
                    if D[i] @ D[j] > 0:
                        continue
                    pt = 0.5 * (P[i] + P[j])
                else:
                    pt = P[i] + _det(D[j], P[i] - P[j]) / dt * D[i]
                dd = D[j] - D[i]
                PP.append(pt)
                DD.append(dd / np.linalg.norm(dd))
            f2, new = _ref_lp2(PP, DD, radius, np.array([-D[i][1], D[i][0]]), True)
            if f2 >= len(PP):
                res = new
            dist = _det(D[i], P[i] - res)
    return res, fail


# ------------------------------------------------------------------------------------------
# random holonomic problems, solved by RVO2 (pyrvo) and by lstp_jax.orca

def _problems(rng, n, a, spread, rad_lo, rad_hi):
    return dict(
        pos=rng.uniform(-spread, spread, (n, a, 2)).astype(np.float32),
        vel=rng.uniform(-1.5, 1.5, (n, a, 2)).astype(np.float32),
        pref=rng.uniform(-2.0, 2.0, (n, a, 2)).astype(np.float32),
        radius=rng.uniform(rad_lo, rad_hi, (n, a)).astype(np.float32),
        tau=rng.uniform(0.5, 5.0, (n, a)).astype(np.float32),
        max_speed=rng.uniform(0.5, 2.0, (n, a)).astype(np.float32),
        ndist=rng.uniform(1.0, 5.0, (n, a)).astype(np.float32),
    )


def _rvo2(pr, k, time_step):
    """Run one RVO2 doStep per problem; return new velocities, lines (direction, point), counts."""
    n, a = pr["radius"].shape
    nv = np.zeros((n, a, 2))
    lines = np.zeros((n, a, k, 2, 2))  # [..., 0] point, [..., 1] direction
    count = np.zeros((n, a), int)
    for p in range(n):
        sim = pyrvo.RVOSimulator()
        sim.set_time_step(time_step)
        for i in range(a):
            sim.add_agent(tuple(map(float, pr["pos"][p, i])), float(pr["ndist"][p, i]), k,
                          float(pr["tau"][p, i]), 1.0, float(pr["radius"][p, i]),
                          float(pr["max_speed"][p, i]), tuple(map(float, pr["vel"][p, i])))
            sim.set_agent_pref_velocity(i, tuple(map(float, pr["pref"][p, i])))
        sim.do_step()
        for i in range(a):
            nv[p, i] = sim.get_agent_velocity(i).to_tuple()
            count[p, i] = sim.get_agent_num_orca_lines(i)
            for j in range(count[p, i]):
                d, q = sim.get_agent_orca_line(i, j)
                lines[p, i, j, 0], lines[p, i, j, 1] = q, d
    return nv, lines, count


def _ours(pr, k, time_step, dtype=jnp.float32):
    def one(pos, vel, pref, radius, tau, ms, nd):
        return orca.holonomic_orca(pos, vel, pref, radius, tau, ms, nd, k, time_step)

    args = [jnp.asarray(pr[n], dtype) for n in ("pos", "vel", "pref", "radius", "tau", "max_speed", "ndist")]
    return [np.asarray(x) for x in jax.jit(jax.vmap(one))(*args)]


def _compare(pr, k, time_step, label):
    nv_r, lines_r, count_r = _rvo2(pr, k, time_step)
    nv, pts, drs, mask, fail = _ours(pr, k, time_step)
    # lines: same neighbours, same order (nearest first), same point and direction
    assert np.array_equal(mask.sum(-1), count_r)
    assert np.all(mask == (np.arange(k) < count_r[..., None]))
    e_pt = np.abs(pts - lines_r[..., 0, :]).max(-1)[mask]
    e_dir = np.abs(drs - lines_r[..., 1, :]).max(-1)[mask]
    assert e_pt.max() < 1e-4 and e_dir.max() < 1e-4, (e_pt.max(), e_dir.max())
    # velocities
    err = np.abs(nv - nv_r).max(-1)
    excluded, worst_ours, worst_rvo = 0, 0.0, 0.0
    for p, i in zip(*np.nonzero(err > 1e-4)):
        m = mask[p, i]
        ms, pref = pr["max_speed"][p, i], pr["pref"][p, i]
        exact, _ = ref_orca_lp(lines_r[p, i, m, 0], lines_r[p, i, m, 1], ms, pref)
        f32_rvo_lines, _ = ref_orca_lp(lines_r[p, i, m, 0], lines_r[p, i, m, 1], ms, pref, np.float32)
        f32_our_lines, _ = ref_orca_lp(pts[p, i, m], drs[p, i, m], ms, pref, np.float32)
        rounding = max(np.abs(x - exact).max() for x in (nv_r[p, i], f32_rvo_lines, f32_our_lines))
        assert rounding > 2e-5, f"{label}: problem {p} agent {i}: {nv[p, i]} vs RVO2 {nv_r[p, i]}"
        assert np.abs(exact - nv[p, i]).max() < 5e-3
        excluded += 1
        worst_ours = max(worst_ours, np.abs(exact - nv[p, i]).max())
        worst_rvo = max(worst_rvo, np.abs(exact - nv_r[p, i]).max())
    lp3 = int((fail < k).sum())
    print(f"\n{label}: {err.size} agent problems ({int(mask.sum())} lines, {lp3} LP3 fallbacks): lines agree "
          f"to {max(e_pt.max(), e_dir.max()):.1e}; velocities of {err.size - excluded} agree to "
          f"{err[err <= 1e-4].max():.1e}; {excluded} ill-conditioned excluded (there, max distance to the exact "
          f"solution: ours {worst_ours:.1e}, RVO2 {worst_rvo:.1e})")
    assert excluded <= 0.03 * err.size
    return nv, pts, drs, mask, fail, lp3


@needs_rvo2
def test_agent_lines_and_lp_match_rvo2():
    rng = np.random.default_rng(0)
    pr = _problems(rng, 300, 6, 2.0, 0.1, 0.6)  # 1800 agent problems, some overlapping
    _, pts, _, mask, fail, lp3 = _compare(pr, 4, 0.1, "random")
    rel = pr["pos"][:, None, :, :] - pr["pos"][:, :, None, :]
    assert lp3 > 20  # the sample exercises the fallback, and collisions (time-step cut-off):
    assert (np.linalg.norm(rel, axis=-1) < pr["radius"][:, None, :] + pr["radius"][:, :, None]).sum() > 100


@needs_rvo2
def test_lp3_infeasible_matches_rvo2():
    rng = np.random.default_rng(1)
    pr = _problems(rng, 150, 8, 0.8, 0.2, 0.4)  # crowded: most programs are infeasible
    nv_r, _, _ = _rvo2(pr, 7, DT)
    nv, _, _, mask, fail, lp3 = _compare(pr, 7, DT, "crowded")
    assert lp3 > 800


def test_lp_exact_in_float64():
    """The same JAX code in float64 equals the sequential float64 port of RVO2's LP."""
    rng = np.random.default_rng(2)
    pr = {**_problems(rng, 60, 6, 2.0, 0.1, 0.6)}
    crowded = _problems(rng, 40, 6, 0.7, 0.2, 0.4)
    pr = {n: np.concatenate([pr[n], crowded[n]]) for n in pr}
    with jax.enable_x64(True):
        nv, pts, drs, mask, fail = _ours(pr, 5, DT, jnp.float64)
    worst, n3 = 0.0, 0
    for p, i in np.ndindex(mask.shape[:2]):
        m = mask[p, i]
        exact, f = ref_orca_lp(pts[p, i, m], drs[p, i, m], pr["max_speed"][p, i].astype(np.float64),
                               pr["pref"][p, i].astype(np.float64))
        worst = max(worst, np.abs(exact - nv[p, i]).max())
        n3 += f < m.sum()
    print(f"\nfloat64: {mask.shape[0] * mask.shape[1]} programs ({n3} LP3), max |jax - ref| = {worst:.1e}")
    assert worst < 1e-9 and n3 > 100


# ------------------------------------------------------------------------------------------
# static obstacles

@needs_rvo2
def test_circle_obstacle_line_matches_rvo2_static_agent():
    """A circle is RVO2's static agent with full responsibility: point = v + u, not v + u/2."""
    rng = np.random.default_rng(3)
    n = 400
    c = rng.uniform(-3, 3, (n, 2)).astype(np.float32)
    r_o = rng.uniform(0.1, 0.7, n).astype(np.float32)
    r_a = rng.uniform(0.1, 0.4, n).astype(np.float32)
    keep = np.linalg.norm(c, axis=1) > (r_o + r_a) * 1.001
    c, r_o, r_a = c[keep], r_o[keep], r_a[keep]
    v = rng.uniform(-2, 2, (len(c), 2)).astype(np.float32)
    tau = rng.uniform(0.5, 4, len(c)).astype(np.float32)
    want = np.zeros((len(c), 2, 2))
    for i in range(len(c)):
        sim = pyrvo.RVOSimulator()
        sim.set_time_step(0.1)
        sim.add_agent((0.0, 0.0), 100.0, 1, float(tau[i]), 1.0, float(r_a[i]), 5.0, tuple(map(float, v[i])))
        sim.add_agent(tuple(map(float, c[i])), 100.0, 1, float(tau[i]), 1.0, float(r_o[i]), 5.0, (0.0, 0.0))
        sim.set_agent_pref_velocity(0, tuple(map(float, v[i])))
        sim.do_step()
        d, q = sim.get_agent_orca_line(0, 0)
        want[i, 0] = v[i] + 2 * (np.asarray(q) - v[i])
        want[i, 1] = d
    z = jnp.zeros(len(c))
    pt, dr = jax.jit(jax.vmap(orca.obstacle_orca_line))(
        jnp.asarray(c), z, jnp.zeros((len(c), 2)), jnp.asarray(r_o), jnp.asarray(r_a), jnp.asarray(v),
        jnp.asarray(1.0 / tau))
    e = max(np.abs(np.asarray(pt) - want[:, 0]).max(), np.abs(np.asarray(dr) - want[:, 1]).max())
    print(f"\ncircle obstacles: {len(c)} lines agree with RVO2 (static agent, u not u/2) to {e:.1e}")
    assert e < 1e-4


def _seg_rect_dist(a, b, c, ex, ey, h):
    """Distance from segments [a_i, b_i] (N, 2) to the rectangle (centre c, axes ex, ey, half h)."""
    R = np.stack([ex, ey])
    A, B = (a - c) @ R.T, (b - c) @ R.T

    def pt_box(p):
        return np.linalg.norm(np.maximum(np.abs(p) - h, 0.0), axis=-1)

    d = np.minimum(pt_box(A), pt_box(B))
    corners = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * h
    ab = B - A
    ab2 = np.maximum((ab * ab).sum(-1), 1e-300)
    for q in corners:
        t = np.clip(((q - A) * ab).sum(-1) / ab2, 0, 1)
        d = np.minimum(d, np.linalg.norm(A + t[:, None] * ab - q, axis=-1))
    # segment crossing the box (slab clipping)
    lo, hi = np.zeros(len(A)), np.ones(len(A))
    for k in range(2):
        dk = ab[:, k]
        par = np.abs(dk) < 1e-15
        t1 = (-h[k] - A[:, k]) / np.where(par, 1, dk)
        t2 = (h[k] - A[:, k]) / np.where(par, 1, dk)
        lo = np.where(par, np.where(np.abs(A[:, k]) <= h[k], lo, 2.0), np.maximum(lo, np.minimum(t1, t2)))
        hi = np.where(par, hi, np.minimum(hi, np.maximum(t1, t2)))
    return np.where(lo <= hi, 0.0, d)


def _vo_margin(y, c, yaw, h, rho, tau):
    """> 0 outside the velocity obstacle, < 0 inside: dist(segment [0, tau y], rect) - rho."""
    ex, ey = np.array([np.cos(yaw), np.sin(yaw)]), np.array([-np.sin(yaw), np.cos(yaw)])
    y = np.atleast_2d(y)
    return _seg_rect_dist(np.zeros_like(y), tau * y, c, ex, ey, h) - rho


def _footprint_cases(rng, n):
    kinds = rng.integers(0, 4, n)  # circle, box, stadium, thin wall
    half = np.zeros((n, 2))
    rad = np.zeros(n)
    for i, kd in enumerate(kinds):
        if kd == 0:
            rad[i] = rng.uniform(0.2, 0.7)
        elif kd == 1:
            half[i] = rng.uniform(0.1, 0.8, 2)
        elif kd == 2:
            half[i] = (rng.uniform(0.3, 1.2), 0.0)
            rad[i] = rng.uniform(0.2, 0.6)
        else:
            half[i] = (rng.uniform(0.5, 2.0), 0.05)
    yaw = rng.uniform(0, np.pi, n)
    ang = rng.uniform(-np.pi, np.pi, n)
    ra = rng.uniform(0.15, 0.3, n)
    dist = np.linalg.norm(half, axis=1) + rad + ra + rng.uniform(0.05, 3.0, n)
    c = dist[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1)
    tau = rng.uniform(0.5, 3.0, n)
    v = rng.uniform(-2.5, 2.5, (n, 2))
    # every other velocity inside the VO: s x for x near the footprint, s in [1/tau, 2/tau]
    inner = c + rng.uniform(-1, 1, (n, 2)) * (half + rad[:, None])
    inner = inner * rng.uniform(1.0, 2.0, n)[:, None] / tau[:, None]
    v[::2] = inner[::2]
    return c, yaw, half, rad, ra, v, tau


def test_obstacle_lines_exact_geometry():
    """Boxes, stadiums, circles, walls: the line is tangent to the exact VO at its closest point."""
    rng = np.random.default_rng(4)
    n = 160
    c, yaw, half, rad, ra, v, tau = _footprint_cases(rng, n)
    args = (c, yaw, half, rad, ra, v, 1 / tau)
    line = jax.jit(jax.vmap(orca.obstacle_orca_line))
    pt32, dr32 = (np.asarray(x, np.float64) for x in line(*(jnp.asarray(x, jnp.float32) for x in args)))
    with jax.enable_x64(True):  # the geometry in float64; float32 is compared with it below
        pt, dr = (np.asarray(x) for x in line(*(jnp.asarray(x, jnp.float64) for x in args)))
    # float32 vs float64: the normal is ill-conditioned only where v is within 1 cm/s of the
    # polygon Q (the analogue of RVO2's |w| ~ 0 at the cut-off centre), q = b - n rho / tau_obst
    nrm64 = np.stack([-dr[:, 1], dr[:, 0]], 1)
    dq = np.linalg.norm(v - (pt - nrm64 * ((rad + ra) / tau)[:, None]), axis=1)
    e32 = np.maximum(np.abs(pt32 - pt).max(1), np.abs(dr32 - dr).max(1))
    assert e32[dq > 0.01].max() < 1e-4, e32[dq > 0.01].max()
    dirs = np.linspace(0, 2 * np.pi, 180, endpoint=False)
    circ = np.stack([np.cos(dirs), np.sin(dirs)], 1)
    n_in = n_out = 0
    for i in range(n):
        rho = rad[i] + ra[i]
        vo = lambda y: _vo_margin(y, c[i], yaw[i], half[i], rho, tau[i])
        b, nrm = pt[i], np.array([-dr[i, 1], dr[i, 0]])  # allowed side = left of the direction
        assert abs(vo(b)[0]) < 1e-9, i  # b lies on the VO boundary
        assert vo(b + 1e-3 * nrm)[0] > 0 and vo(b - 1e-3 * nrm)[0] < 0, i  # n points out of the VO
        # every VO point is on the forbidden side: y = s x, x in S, s >= 1/tau
        ex, ey = np.array([np.cos(yaw[i]), np.sin(yaw[i])]), np.array([-np.sin(yaw[i]), np.cos(yaw[i])])
        corners = c[i] + np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) @ (half[i][:, None] * np.stack([ex, ey]))
        normals = np.stack([ey, -ex, -ey, ex])
        t = np.linspace(0, 1, 40)[:, None, None]
        edges = (corners[None] * (1 - t) + np.roll(corners, -1, 0)[None] * t + rho * normals[None]).reshape(-1, 2)
        arcs = (corners[:, None, :] + rho * circ[None, ::2]).reshape(-1, 2)
        xs = np.concatenate([edges, arcs])  # ∂S (plus interior arc points)
        s = np.geomspace(1 / tau[i], 30 / tau[i], 80)
        ys = (s[:, None, None] * xs[None]).reshape(-1, 2)
        assert ((ys - b) @ nrm).max() < 1e-6, i
        # b is the boundary point closest to v
        dv = np.linalg.norm(v[i] - b)
        if vo(v[i])[0] > 0:
            n_out += 1
            assert dv <= np.linalg.norm(ys - v[i], axis=1).min() + 2e-3, i
        else:
            n_in += 1
            lo, hi = np.zeros(len(circ)), np.full(len(circ), 50.0)
            for _ in range(32):
                mid = 0.5 * (lo + hi)
                inside = vo(v[i] + mid[:, None] * circ) <= 0
                lo, hi = np.where(inside, mid, lo), np.where(inside, hi, mid)
            assert dv <= hi.min() + 1e-4 and hi.min() <= 1.01 * dv + 1e-3, i
    print(f"\nobstacle lines: {n} footprints ({n_out} velocities outside the VO, {n_in} inside) exact in "
          f"float64; float32 agrees to {e32[dq > 0.01].max():.1e} ({int((dq <= 0.01).sum())} with |v - Q| < 1 cm/s "
          f"not compared)")
    assert n_in > 20 and n_out > 20


def test_obstacle_collision_line():
    """Overlapping a footprint: the line passes through 0 and forbids approaching its closest point."""
    c = jnp.array([0.5, 0.1])
    pt, dr = jax.jit(orca.obstacle_orca_line)(c, jnp.array(0.0), jnp.array([0.4, 0.0]), jnp.array(0.3), jnp.array(0.2),
                                     jnp.array([1.0, 0.0]), jnp.array(1.0))
    nrm = np.array([-dr[1], dr[0]])
    np.testing.assert_allclose(pt, 0.0, atol=1e-7)
    np.testing.assert_allclose(nrm, -np.array([0.1, 0.1]) / math.hypot(0.1, 0.1), atol=1e-6)  # away from (0.1, 0.1)


# ------------------------------------------------------------------------------------------
# trackable velocities and the controller

def test_trackable_set_matches_tracking_simulation():
    cfg = OrcaConfig()
    th = np.linspace(-np.pi, np.pi, 241)[1:]
    th = th[np.abs(th) > 1e-3]
    speed = jax.jit(lambda a: orca.trackable_speed(a, V_MAX, W_MAX, cfg.epsilon, cfg.T))
    vmax = np.asarray(speed(jnp.asarray(th)), np.float64)

    def manoeuvre(V, theta):
        t_eff = max(cfg.T, abs(theta) / W_MAX)
        w = theta / t_eff
        x = theta / 2
        v = V * x / math.tan(x)
        t = np.linspace(0, t_eff, 2001)
        robot = (v / w) * np.stack([np.sin(w * t), 1 - np.cos(w * t)], 1)
        holo = V * t[:, None] * np.array([np.cos(theta), np.sin(theta)])
        return np.linalg.norm(robot - holo, axis=1).max(), v

    for a, V in zip(th, vmax):
        err, v = manoeuvre(V, a)
        assert err <= cfg.epsilon * (1 + 1e-6) and v <= V_MAX * (1 + 1e-6) and V <= V_MAX + 1e-6
        err2, v2 = manoeuvre(1.01 * V, a)
        assert err2 > cfg.epsilon or v2 > V_MAX or 1.01 * V > V_MAX  # the bound is tight
    poly, pts, drs = (np.asarray(x, np.float64) for x in jax.jit(
        lambda y: (orca.kinematic_polygon(y, V_MAX, W_MAX, cfg),) + orca.kinematic_lines(y, V_MAX, W_MAX, cfg))(
        jnp.array(0.3)))
    np.testing.assert_allclose(poly[0], V_MAX * np.array([math.cos(0.3), math.sin(0.3)]), atol=1e-6)
    assert (drs[:, 0] * pts[:, 1] - drs[:, 1] * pts[:, 0]).max() < 0  # v = 0 strictly inside every edge
    # the half-planes' intersection lies inside the trackable set and covers most of it
    g = np.linspace(-1.05, 1.05, 211)
    grid = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    inside = ((drs[None, :, 0] * (pts[None, :, 1] - grid[:, None, 1])
               - drs[None, :, 1] * (pts[None, :, 0] - grid[:, None, 0])) <= 0).all(1)
    rel = np.arctan2(grid[:, 1], grid[:, 0]) - 0.3
    bound = np.asarray(speed(jnp.asarray(np.arctan2(np.sin(rel), np.cos(rel)))), np.float64)
    assert np.all(np.linalg.norm(grid[inside], axis=1) <= bound[inside] * (1 + 1e-6))
    th = np.linspace(-np.pi, np.pi, 20001)
    full = 0.5 * np.trapezoid(np.asarray(speed(jnp.asarray(th)), np.float64) ** 2, th)
    assert inside.sum() * (g[1] - g[0]) ** 2 > 0.93 * full


def test_config_validation():
    assert OrcaConfig().validate() == OrcaConfig()
    for bad in (dict(epsilon=0.0), dict(kin_edges=2), dict(max_neighbors=-1), dict(right_hand_bias=2.0),
                dict(tau=float("nan"))):
        with pytest.raises(ValueError, match=next(iter(bad))):
            OrcaConfig(**bad).validate()


def test_tracking_controller():
    yaw = jnp.zeros(5)
    vh = jnp.array([[0.8, 0.0], [0.8, 1e-7], [0.0, 0.5], [-0.4, 0.0], [0.5, -0.5]])
    cmd = np.asarray(jax.jit(orca.tracking_control, static_argnums=4)(vh, yaw, V_MAX, W_MAX, 0.2))
    np.testing.assert_allclose(cmd[0], [0.8, 0.0], atol=1e-6)
    np.testing.assert_allclose(cmd[1], [0.8, 0.0], atol=1e-5)
    th = math.pi / 2
    np.testing.assert_allclose(cmd[2], [0.5 * th * math.sin(th) / (2 * (1 - math.cos(th))), W_MAX], atol=1e-6)
    np.testing.assert_allclose([cmd[3, 0], abs(cmd[3, 1])], [0.0, W_MAX], atol=1e-6)  # straight behind
    th = -math.pi / 4
    V = 0.5 * math.sqrt(2)
    np.testing.assert_allclose(cmd[4], [V * th * math.sin(th) / (2 * (1 - math.cos(th))), max(th / 0.2, -W_MAX)], atol=1e-6)


# ------------------------------------------------------------------------------------------
# closed loop

def _obstacles(specs):
    a = np.asarray(specs, np.float32).reshape(-1, 7)  # x, y, yaw, hx, hy, r, valid
    return Obstacles(shape=jnp.zeros(len(a), jnp.int32), pos=jnp.asarray(a[:, :2]), yaw=jnp.asarray(a[:, 2]),
                     half=jnp.asarray(a[:, 3:5]), radius=jnp.asarray(a[:, 5]), valid=jnp.asarray(a[:, 6] > 0))


def _unicycle(pos, yaw, cmd, dt):
    """Exact arc integration of (v, w) over dt (chord form, exact for any w)."""
    v, w = cmd[:, 0], cmd[:, 1]
    h = w * dt / 2
    small = jnp.abs(h) < 1e-4
    sinc = jnp.where(small, 1 - h * h / 6, jnp.sin(h) / jnp.where(small, 1.0, h))
    chord = v * dt * sinc
    return pos + chord[:, None] * jnp.stack([jnp.cos(yaw + h), jnp.sin(yaw + h)], 1), yaw + w * dt


@jax.jit
def _rollout(obstacles, pos0, yaw0, goal, active0):
    """1500 steps of NH-ORCA + exact unicycle; arrived robots (0.1 m) freeze as static disks;
    robots with active0 False are static from the start."""
    def step(c, _):
        pos, yaw, vxy, active = c
        cmd = orca.orca_command(pos, yaw, vxy, goal, active, obstacles, R_ROBOT, V_MAX, W_MAX)
        pos2, yaw2 = _unicycle(pos, yaw, cmd, DT)
        vxy = cmd[:, :1] * jnp.stack([jnp.cos(yaw2), jnp.sin(yaw2)], 1)
        active = active & (jnp.linalg.norm(pos2 - goal, axis=1) >= 0.1)
        return (pos2, yaw2, vxy, active), (pos2, active, cmd)

    c0 = (pos0, yaw0, jnp.zeros_like(pos0), active0)
    return jax.lax.scan(step, c0, None, length=1500)[1]


def _circle_swap(n=8, radius=3.0):
    ang = 2 * np.pi * np.arange(n) / n
    pos0 = (radius * np.stack([np.cos(ang), np.sin(ang)], 1)).astype(np.float32)
    return pos0, (ang + np.pi).astype(np.float32), -pos0


def test_circle_swap_unicycle():
    pos0, yaw0, goal = _circle_swap()
    traj, active, cmd = map(np.asarray, _rollout(_obstacles([0] * 7), jnp.asarray(pos0), jnp.asarray(yaw0),
                                                 jnp.asarray(goal), jnp.ones(8, bool)))
    d = np.linalg.norm(traj[:, :, None] - traj[:, None, :], axis=-1) + 1e9 * np.eye(8)
    arrive = active.sum(0)
    print(f"\ncircle swap (unicycle): arrival steps {arrive.tolist()}, min centre distance {d.min():.3f} m")
    assert not active[-1].any()
    assert d.min() > 2 * R_ROBOT + 0.01
    assert (cmd[..., 0] >= 0).all() and (cmd[..., 0] <= V_MAX).all() and (np.abs(cmd[..., 1]) <= W_MAX + 1e-6).all()


@pytest.mark.parametrize("name, spec", [
    ("circle", [0.0, 0.0, 0.0, 0.0, 0.0, 0.5, 1]),
    ("box", [0.0, 0.0, 0.3, 0.5, 0.5, 0.0, 1]),
])
def test_goal_behind_obstacle(name, spec):
    obs = _obstacles(spec + [5.0, 5.0, 0.0, 1.0, 0.0, 0.5, 0])  # plus an invalid padding slot far away
    pos0, goal = np.array([[-2.5, 0.0]], np.float32), np.array([[2.5, 0.0]], np.float32)
    traj, active, _ = map(np.asarray, _rollout(obs, jnp.asarray(pos0), jnp.zeros(1), jnp.asarray(goal),
                                               jnp.ones(1, bool)))
    clr = np.asarray(orca.footprint_clearance(jnp.asarray(traj[:, 0]), obs))[:, 0] - R_ROBOT
    print(f"\n{name}: arrived after {int(active.sum())} steps, min clearance {clr.min():.3f} m")
    assert not active[-1, 0] and clr.min() > 0.01


def test_forward_clip_prevents_creeping_into_obstacle():
    """Starting inside the epsilon band, heading into a box face: the robot turns before it drives
    (plain NH-ORCA penetrates the box by 3-9 cm here, see the module doc)."""
    obs = _obstacles([0.0, 0.0, 0.0, 0.5, 0.5, 0.0, 1] + [5.0, 5.0, 0.0, 1.0, 0.0, 0.5, 0])
    pos0, goal = np.array([[-0.5 - R_ROBOT - 0.04, 0.3]], np.float32), np.array([[2.0, 2.0]], np.float32)
    traj, active, _ = map(np.asarray, _rollout(obs, jnp.asarray(pos0), jnp.array([0.5]), jnp.asarray(goal),
                                               jnp.ones(1, bool)))
    clr = np.asarray(orca.footprint_clearance(jnp.asarray(traj[:, 0]), obs))[:, 0] - R_ROBOT
    print(f"\nforward clip: arrived after {int(active.sum())} steps, min clearance {clr.min():.3f} m")
    assert not active[-1, 0] and clr.min() > OrcaConfig().forward_clip_margin - 1e-3


def test_inactive_robot_is_avoided_and_batches():
    """A frozen robot on the path is a static disk; orca_command vmaps over scenes (same shapes as
    the circle swap, so the rollout is compiled once)."""
    pos = np.array([[-2.0, 0.0], [0.0, 0.02]] + [[10.0 + 2 * k, 10.0] for k in range(6)], np.float32)
    goal = pos.copy()
    goal[0] = (2.0, 0.0)
    act = np.zeros((2, 8), bool)
    act[0, 0] = True
    act[1, :2] = True
    obs = _obstacles([0] * 7)
    f = jax.jit(jax.vmap(lambda p, a: orca.orca_command(p, jnp.zeros(8), jnp.zeros((8, 2)), jnp.asarray(goal), a,
                                                        obs, R_ROBOT, V_MAX, W_MAX)))
    cmd = np.asarray(f(jnp.stack([jnp.asarray(pos)] * 2), jnp.asarray(act)))
    assert cmd.shape == (2, 8, 2) and np.all(np.isfinite(cmd))
    assert np.all(cmd[0, 1:] == 0) and np.all(cmd[1, 2:] == 0) and cmd[0, 0, 0] > 0
    traj, active, cmd_roll = map(np.asarray, _rollout(obs, jnp.asarray(pos), jnp.zeros(8), jnp.asarray(goal),
                                                      jnp.asarray(act[0])))
    np.testing.assert_allclose(cmd_roll[0], cmd[0], atol=1e-6)  # vmapped == unbatched
    d = np.linalg.norm(traj[:, 0] - traj[:, 1], axis=-1)
    print(f"\ninactive disk on the path: robot arrived after {int(active[:, 0].sum())} steps, "
          f"min centre distance {d.min():.3f} m")
    assert not active[-1, 0] and d.min() > 2 * R_ROBOT + 0.01 and np.all(traj[:, 1:] == pos[1:])


def test_circle_swap_navenv():
    """The same swap through the simulator (actuator rate limits, collision handling), no noise."""
    env_mod = pytest.importorskip("lstp_jax.env")
    if not hasattr(getattr(env_mod, "NavEnv", None), "step_command"):
        pytest.skip("lstp_jax.env.NavEnv.step_command not available")
    from lstp_jax.config import Config, WorldConfig
    from lstp_jax.types import Scene

    pos0, yaw0, goal = _circle_swap()
    cfg = Config(name="swap-8", world=WorldConfig(arena=(8.0, 8.0), num_agents=8, num_obstacles=0))
    cfg = cfg.without_noise().eval_mode()
    obs = _obstacles([0] * 7)
    scene = Scene(obstacles=obs, start_pos=jnp.asarray(pos0), start_yaw=jnp.asarray(yaw0), goal=jnp.asarray(goal),
                  pool=jnp.zeros((cfg.world.pool_size, 2)), pool_valid=jnp.zeros(cfg.world.pool_size, bool),
                  ok=jnp.array(True))
    env = env_mod.NavEnv(cfg, scene)
    rb = cfg.robot

    @jax.jit
    def run(key):
        state, _ = env.reset_to(key, scene)

        def step(state, k):
            vxy = state.vel[:, :1] * jnp.stack([jnp.cos(state.yaw), jnp.sin(state.yaw)], 1)
            cmd = orca.orca_command(state.pos, state.yaw, vxy, state.goal, state.active, obs, rb.radius, rb.v_max,
                                    rb.w_max)
            state, _, _, _, info = env.step_command(k, state, cmd)
            return state, (state.pos, info["collided"], info["arrived"])

        return jax.lax.scan(step, state, jax.random.split(key, 650))

    state, (traj, collided, arrived) = run(jax.random.PRNGKey(0))
    traj, collided, arrived = map(np.asarray, (traj, collided, arrived))
    d = np.linalg.norm(traj[:, :, None] - traj[:, None, :], axis=-1) + 1e9 * np.eye(8)
    steps = [int(np.argmax(arrived[:, i])) + 1 if arrived[:, i].any() else -1 for i in range(8)]
    print(f"\ncircle swap (NavEnv): arrival steps {steps}, min centre distance {d.min():.3f} m")
    assert not collided.any() and arrived.any(0).all() and not np.asarray(state.active).any()
    assert d.min() > 2 * rb.radius + 0.01


def test_preferred_velocity_override():
    """orca_command(pref=...): None is the straight line to the goal, bit for bit; a given pref is
    what a robot with nothing near it tracks (heading turned towards it)."""
    pos0, yaw0, goal = _circle_swap()
    pos, yaw, goal = jnp.asarray(pos0), jnp.asarray(yaw0), jnp.asarray(goal)
    obs = _obstacles([0] * 7)
    cmd = jax.jit(lambda p, y, g, pref: orca.orca_command(p, y, jnp.zeros_like(p), g, jnp.ones(len(p), bool), obs,
                                                          R_ROBOT, 1.0, np.pi, pref=pref))
    pref = orca.preferred_velocity(pos, goal, 1.0, orca.OrcaConfig().slow_radius)
    base = jax.jit(lambda p, y, g: orca.orca_command(p, y, jnp.zeros_like(p), g, jnp.ones(len(p), bool), obs,
                                                     R_ROBOT, 1.0, np.pi))(pos, yaw, goal)
    np.testing.assert_array_equal(np.asarray(base), np.asarray(cmd(pos, yaw, goal, pref)))
    # one robot alone, facing +x, asked to go +y: it turns left (w > 0), as for a goal on its left
    one = cmd(jnp.zeros((1, 2)), jnp.zeros(1), jnp.array([[5.0, 0.0]]), jnp.array([[0.0, 1.0]]))
    assert float(one[0, 1]) > 1.0
