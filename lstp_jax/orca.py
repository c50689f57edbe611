"""NH-ORCA (Alonso-Mora, Breitenmoser, Rufli, Beardsley, Siegwart 2013) in JAX (SPEC §9).

Every robot i computes a *holonomic* ORCA velocity ``v_H`` (van den Berg et al. 2011, as the
RVO2 library computes it) with its radius enlarged by the tracking error ``epsilon``, subject
to the velocities a differential-drive robot can track within ``epsilon``, and then follows
``v_H`` with the NH-ORCA tracking controller. All shapes are fixed; every branch is a
``jnp.where`` select or a ``lax.while_loop`` with a batched predicate, so the functions
jit-compile and vmap (no ``lax.cond``, no Python control flow on traced values).

Constraint slots
----------------
Each robot solves one 2D linear program over a fixed list of half-planes ("lines" in RVO2's
convention: a ``point`` on the boundary and a unit ``direction``; the allowed side is the
*left* of the direction, i.e. ``det(direction, point - v) <= 0``). Slots, in this order:

1. ``max_obstacles`` static-obstacle lines (hard, like RVO2's obstacle lines),
2. ``kin_edges`` trackable-velocity lines (hard),
3. ``max_neighbors`` agent lines (soft: relaxed by linear program 3 when infeasible).

Unused slots have ``mask == False`` and never constrain anything. Hard lines always admit
``v = 0`` (see below), so the hard set is never empty.

Agent lines (``agent_orca_lines``)
----------------------------------
Exactly RVO2's ``Agent::computeNewVelocity`` construction: the velocity obstacle truncated at
``tau``; ``u`` is the vector from the relative velocity to the closest point of the VO's
boundary (cut-off circle or a leg); the line passes through ``v + responsibility * u``
(RVO2: 1/2) with direction perpendicular to ``u``. Agents already overlapping use the cut-off
circle of one time step (``time_step``), as RVO2 does. Inactive robots are static disks: the
active robot takes full responsibility (``u``, not ``u/2``) and their velocity is taken as 0.

Static-obstacle lines (``obstacle_orca_line``)
----------------------------------------------
A footprint F is a rectangle (half-extents h, yaw) Minkowski-summed with a disk r_o; the robot
(radius R, already enlarged by epsilon) collides with it iff its centre is in
S = rect ⊕ D(rho), rho = r_o + R, convex. In velocity space, relative to the robot, the
velocity obstacle over ``tau_obst`` is

    VO = { s x : x in S - p, s >= 1/tau_obst } = (S - p)/tau_obst ⊕ cone(S - p),

a Minkowski sum of convex sets, hence convex. Writing S - p = rect' ⊕ D(rho),
VO = Q ⊕ D(rho/tau_obst) with the convex polygon Q = rect'/tau_obst ⊕ cone(S - p). The cone is
spanned by the two tangent legs from the robot to S (the extreme tangents to the four disks
D(vertex_k, rho)). Q's boundary is the left ray (from the vertex of the left tangent, along
the left leg), the right ray, and the rectangle edges whose outward normals n satisfy
n·l <= 0 and n·r <= 0 (the polar of the cone: the "front" edges facing the robot). The
closest point b of ∂VO to the current velocity v is the closest point q of ∂Q pushed out by
rho/tau_obst along the outward normal n there (the normal of the nearest feature when v is
inside Q, (v - q)/|v - q| otherwise). The line passes through b with outward normal n: the
robot takes full responsibility (the obstacle does not move), as RVO2 does for its polygons.
For a circle (h = 0) this is the exact truncated cone, identical to RVO2's agent line for a
static agent with responsibility 1 (tested). Every such line admits v = 0, because
b ∈ VO ⊂ cone and n is in the cone's polar, so n·(0 - b) >= 0. A robot already overlapping S
gets RVO2's obstacle-collision line: through 0, allowing only velocities that do not approach
the closest footprint point. Unlike RVO2 there is no "already covered" pruning (not needed:
the hard lines always share v = 0). The ``max_obstacles`` obstacles of smallest clearance
within ``tau_obst * v_max + R`` are used (RVO2's obstacle range).

Trackable holonomic velocities (``kinematic_lines``)
----------------------------------------------------
NH-ORCA's tracking model: to track a holonomic velocity of speed V_H at angle theta relative
to the heading, the robot turns with constant w = theta / T_eff and constant
v = V_H theta sin(theta) / (2 (1 - cos theta)) for T_eff = max(T, |theta| / w_max), then drives
straight at V_H. This v makes the turn end on the projection of the holonomic trajectory's
point V_H T_eff (cos theta, sin theta) onto the chord direction theta/2; the tracking error
grows monotonically during the turn (checked numerically) and then stays at its final value

    E(V_H, theta) = V_H T_eff sin(|theta| / 2).

The trackable set is therefore { V_H e^{i theta} : V_H <= Vmax(theta) } with

    Vmax(theta) = min( epsilon / (T_eff sin(|theta|/2)),            (tracking error <= epsilon)
                       v_max 2 (1 - cos theta) / (theta sin theta),   (v <= v_max; -> v_max at 0)
                       v_max )                                       (holonomic speed <= v_max)

(w <= w_max is in T_eff.) It is approximated by the polygon through the ``kin_edges``
boundary points at theta_k = 2 pi k / kin_edges (k = 0 is straight ahead at v_max), rotated
with the robot's heading; each edge is one half-plane. The set is star-shaped about 0, so the
intersection of the edge half-planes is a convex subset of the polygon, and (tested) of the
trackable set. The set is convex except for a shallow dent straight behind the robot (the
w_max-limited part, depth ~1e-4 m/s), which the half-planes simply cut off; with 24 edges the
convex polygon covers 95% of the trackable set's area. Vmax(pi) = epsilon w_max / pi > 0, so
v = 0 is strictly inside.

Linear programs (``linear_program2`` / ``linear_program3``)
-----------------------------------------------------------
RVO2's incremental 2D linear programs (de Berg et al.; randomised incremental LP in the
order of the lines): LP1 optimises on one line under the previous lines and the speed
circle; LP2 adds lines one by one and reports the first line on which it fails; LP3, when
LP2 fails, minimises the largest violation of the soft lines while keeping the hard ones,
by projecting the earlier soft lines on each violated line and solving a direction-optimal
LP2. Written over fixed slots with masks as ``lax.while_loop``s that jump to the next
violated line (identical to RVO2's sequential scan, since the result only changes at
violated lines), so a robot whose program is feasible costs a few iterations only and LP3
costs nothing when LP2 succeeded. One deliberate numerical difference: LP1's discriminant is
r^2 - det(d, p)^2 (RVO2: (p·d)^2 + r^2 - |p|^2, equal for |d| = 1), which does not cancel for
the far-away points of collision-case lines; where that cancellation makes RVO2's float32
result wrong (up to 7e-2 on random LP3 problems), ours stays within 1e-4 of the exact float64
solution (see tests/test_orca.py). Agent lines stay in RVO2's order (nearest first), so LP3
matches RVO2; the hard kinematic lines are taken in a scrambled order, which changes nothing
but the number of iterations.

Tracking controller (``tracking_control``)
------------------------------------------
theta_H = angle of v_H relative to the heading (wrapped to (-pi, pi]);
w = clip(theta_H / T, +-w_max); v = V_H theta_H sin theta_H / (2 (1 - cos theta_H))
= V_H x / tan x with x = theta_H / 2 (-> V_H as theta_H -> 0), clipped to [0, v_max]. When
V_H is ~0 the robot turns towards its preferred velocity instead (it cannot move anyway).

Forward clip (``forward_clip``, on by default; off = plain NH-ORCA)
------------------------------------------------------------------
NH-ORCA bounds the tracking error of one manoeuvre, but it re-plans every step from the
robot's actual pose. A robot that is already inside the epsilon band of an obstacle gets
RVO2's collision line (v_H may not approach), yet while it turns towards that tangential v_H
it drives forward along a heading that points into the obstacle, and the restarted
manoeuvres add up: measured with an exact unicycle, a robot starting 4 cm from a box face,
heading 0-46 deg into it, penetrates the box by 3-9 cm; in 100 random ``single-30`` episodes
(NavEnv, noise on) 6% collide this way, in ``multi-10`` 11% of 100 robots. The clip caps the
commanded v so that the *actual* velocity v * heading keeps every static-obstacle line, relaxed
by the approach speed that would use up the clearance left above ``forward_clip_margin``
within ``tau_obst``. The robot then turns first and drives afterwards: 0% collisions in the
same runs (success 24% vs 23% single-30, 41% vs 40% multi-10); the remaining failures are
traps (local minima in front of obstacle clusters).

Preferred velocity and the right-hand rule
------------------------------------------
v_pref points at the goal at v_max, slowing linearly within ``slow_radius``. ORCA deadlocks in
symmetric crowds (RVO2's own circle example perturbs v_pref randomly for that reason; measured
here: 8 robots swapping across a 3 m circle jam in a ring around the centre, holonomic RVO2
included, with or without 3 cm start jitter). NH-ORCA's narrow trackable set makes it worse.
We use a deterministic right-hand rule instead: while another *active* robot is within
``right_hand_dist``, v_pref is turned clockwise by ``right_hand_bias``, so approaching robots
all veer right and form a roundabout. Single robots among obstacles (Table I) are unaffected.
Measured (unicycle, 1500 steps): 4-14 robots on 2.5-4 m circles all arrive for a bias of
0.35 rad (20 deg) and 3 m; 0.25 rad / 2 m still jams some of them.

Defaults (``OrcaConfig``)
-------------------------
epsilon 0.05 m, T 0.2 s (12 control steps at 60 Hz: the discrete heading loop
theta <- theta (1 - dt/T) is well damped), tau 2 s, tau_obst 1 s, 8 neighbours within 5 m
(two robots at 1 m/s close 4 m in tau = 2 s), 8 obstacles, 24 kinematic edges, collision
time step 1/60 s, preferred speed v_max slowing linearly within the last 1 m, right-hand rule
0.35 rad within 3 m, forward clip on with a 2 cm margin.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
from jax import lax

from lstp_jax.types import Obstacles

RVO_EPSILON = 1e-5
"""RVO2's parallel-line tolerance (``RVO_EPSILON``)."""


@dataclass(frozen=True)
class OrcaConfig:
    """NH-ORCA parameters (SPEC §9); frozen so ``jax.jit`` can close over it."""

    epsilon: float = 0.05  # m, tracking error allowed; the radius is enlarged by it
    T: float = 0.2  # s, tracking time constant (heading converges in ~T; >> dt = 1/60)
    tau: float = 2.0  # s, agent-agent time horizon
    tau_obst: float = 1.0  # s, agent-obstacle time horizon
    time_step: float = 1.0 / 60.0  # s, cut-off of the collision case (RVO2's timeStep)
    max_neighbors: int = 8  # K nearest robots considered
    neighbor_dist: float = 5.0  # m, robots farther than this are ignored
    max_obstacles: int = 8  # nearest static obstacles considered
    kin_edges: int = 24  # half-planes approximating the trackable-velocity set
    slow_radius: float = 1.0  # m, preferred speed ramps down linearly inside this goal distance
    forward_clip: bool = True  # clip v so that v * heading keeps the static-obstacle lines (see doc)
    forward_clip_margin: float = 0.02  # m, clearance the forward clip never lets the robot go below
    right_hand_bias: float = 0.35  # rad, v_pref turned clockwise while another active robot is near
    right_hand_dist: float = 3.0  # m, "near" for the right-hand rule (centre distance)

    def validate(self) -> "OrcaConfig":
        if not (isinstance(self.right_hand_bias, (int, float)) and abs(self.right_hand_bias) < math.pi / 2):
            raise ValueError(f"OrcaConfig.right_hand_bias = {self.right_hand_bias!r} is invalid; "
                             "allowed: (-pi/2, pi/2) rad")
        for n in ("epsilon", "T", "tau", "tau_obst", "time_step", "neighbor_dist", "slow_radius",
                  "right_hand_dist", "forward_clip_margin"):
            v = getattr(self, n)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"OrcaConfig.{n} = {v!r} is invalid; allowed: a finite number > 0")
        for n, lo in (("max_neighbors", 0), ("max_obstacles", 0), ("kin_edges", 3)):
            v = getattr(self, n)
            if not (isinstance(v, int) and v >= lo):
                raise ValueError(f"OrcaConfig.{n} = {v!r} is invalid; allowed: an integer >= {lo}")
        return self


# ------------------------------------------------------------------------------------------
# small vector helpers (last axis = xy)

def _det(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _dot(a, b):
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]


def _perp_right(n):
    """RVO2 line direction whose allowed (left) side is along the normal n: (n.y, -n.x)."""
    return jnp.stack([n[..., 1], -n[..., 0]], -1)


def _safe_normalize(v, fallback):
    n2 = _dot(v, v)
    ok = n2 > 0
    return jnp.where(ok[..., None], v / jnp.sqrt(jnp.where(ok, n2, 1.0))[..., None], fallback)


def _rot(v, c, s):
    return jnp.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], -1)


# ------------------------------------------------------------------------------------------
# agent lines (RVO2)

def agent_orca_lines(rel_pos, rel_vel, vel, combined_radius, inv_tau, inv_time_step, responsibility=0.5):
    """ORCA lines of one robot against its neighbours, as RVO2 builds them.

    rel_pos = p_other - p_self, rel_vel = v_self - v_other, vel = v_self (all (..., 2));
    combined_radius, inv_tau, inv_time_step, responsibility broadcast against (...).
    Returns (point, direction), each (..., 2).
    """
    rel_pos, rel_vel, vel = jnp.asarray(rel_pos), jnp.asarray(rel_vel), jnp.asarray(vel)
    dist_sq = _dot(rel_pos, rel_pos)
    rr = combined_radius
    rr_sq = rr * rr
    inv_tau = jnp.asarray(inv_tau, rel_pos.dtype)
    inv_dt = jnp.asarray(inv_time_step, rel_pos.dtype)
    e1 = jnp.zeros_like(rel_pos).at[..., 0].set(1.0)

    # no collision: cut-off circle at rel_pos / tau, or the legs
    w = rel_vel - inv_tau[..., None] * rel_pos
    w_len_sq = _dot(w, w)
    dp1 = _dot(w, rel_pos)
    on_circle = (dp1 < 0) & (dp1 * dp1 > rr_sq * w_len_sq)
    w_len = jnp.sqrt(w_len_sq)
    unit_w = w / jnp.where(w_len > 0, w_len, 1.0)[..., None]
    dir_c = _perp_right(unit_w)
    u_c = (rr * inv_tau - w_len)[..., None] * unit_w

    leg = jnp.sqrt(jnp.maximum(dist_sq - rr_sq, 0.0))
    px, py = rel_pos[..., 0], rel_pos[..., 1]
    dsq = jnp.where(dist_sq > 0, dist_sq, 1.0)
    left = jnp.stack([px * leg - py * rr, px * rr + py * leg], -1) / dsq[..., None]
    right = -jnp.stack([px * leg + py * rr, -px * rr + py * leg], -1) / dsq[..., None]
    dir_l = jnp.where((_det(rel_pos, w) > 0)[..., None], left, right)
    u_l = _dot(rel_vel, dir_l)[..., None] * dir_l - rel_vel

    dir_nc = jnp.where(on_circle[..., None], dir_c, dir_l)
    u_nc = jnp.where(on_circle[..., None], u_c, u_l)

    # collision: cut-off circle of one time step
    w2 = rel_vel - inv_dt * rel_pos
    w2_len = jnp.sqrt(_dot(w2, w2))
    unit_w2 = jnp.where((w2_len > 0)[..., None], w2 / jnp.where(w2_len > 0, w2_len, 1.0)[..., None], e1)
    dir_col = _perp_right(unit_w2)
    u_col = (rr * inv_dt - w2_len)[..., None] * unit_w2

    collide = ~(dist_sq > rr_sq)
    direction = jnp.where(collide[..., None], dir_col, dir_nc)
    u = jnp.where(collide[..., None], u_col, u_nc)
    point = vel + jnp.asarray(responsibility, rel_pos.dtype)[..., None] * u
    return point, direction


# ------------------------------------------------------------------------------------------
# static obstacle lines (exact convex footprints)

def footprint_clearance(p, obstacles: Obstacles):
    """Signed distance (..., M) from points p (..., 2) to every footprint (ignores ``valid``)."""
    d = p[..., None, :] - obstacles.pos
    c, s = jnp.cos(obstacles.yaw), jnp.sin(obstacles.yaw)
    q = jnp.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], -1)
    e = jnp.abs(q) - obstacles.half
    outside = jnp.sqrt(_dot(jnp.maximum(e, 0.0), jnp.maximum(e, 0.0)))
    inside = jnp.minimum(jnp.max(e, -1), 0.0)
    return outside + inside - obstacles.radius


def obstacle_orca_line(rel_center, yaw, half, radius, agent_radius, vel, inv_tau):
    """The ORCA line of a robot against one static convex footprint (full responsibility).

    rel_center = obstacle centre - robot position (2,); yaw (), half (2,), radius () describe
    the footprint; agent_radius () the robot (already enlarged); vel (2,) the robot's velocity;
    inv_tau = 1 / tau_obst. Returns (point (2,), direction (2,)). See the module docstring.
    """
    dtype = rel_center.dtype
    rho = radius + agent_radius
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    ex = jnp.stack([c, s])
    ey = jnp.stack([-s, c])
    sx = jnp.array([1.0, -1.0, -1.0, 1.0], dtype)
    sy = jnp.array([1.0, 1.0, -1.0, -1.0], dtype)
    verts = rel_center + (sx * half[0])[:, None] * ex + (sy * half[1])[:, None] * ey  # CCW
    normals = jnp.stack([ey, -ex, -ey, ex])  # outward normal of edge k (vertex k -> k+1)

    # collision test: closest point of the rectangle to the robot (at the origin)
    q_local = jnp.stack([-_dot(rel_center, ex), -_dot(rel_center, ey)])
    cl = jnp.clip(q_local, -half, half)
    closest = rel_center + cl[0] * ex + cl[1] * ey
    dist_rect = jnp.sqrt(_dot(closest, closest))
    collide = dist_rect < rho
    away_fallback = _safe_normalize(-rel_center, jnp.array([1.0, 0.0], dtype))
    n_col = _safe_normalize(-closest, away_fallback)
    point_col = jnp.zeros(2, dtype)
    dir_col = _perp_right(n_col)

    # tangent legs: extreme tangents from the origin to the disks D(vertex_k, rho)
    d0 = _safe_normalize(rel_center, jnp.array([1.0, 0.0], dtype))
    vlen = jnp.sqrt(_dot(verts, verts))
    beta = jnp.arctan2(_det(d0, verts), _dot(d0, verts))
    alpha = jnp.arcsin(jnp.clip(rho / jnp.where(vlen > 0, vlen, 1.0), 0.0, 1.0))
    i_l = jnp.argmax(beta + alpha)
    i_r = jnp.argmin(beta - alpha)
    th_l = (beta + alpha)[i_l]
    th_r = (beta - alpha)[i_r]
    l_dir = _rot(d0, jnp.cos(th_l), jnp.sin(th_l))
    r_dir = _rot(d0, jnp.cos(th_r), jnp.sin(th_r))
    n_l = jnp.stack([-l_dir[1], l_dir[0]])  # outside of VO is left of the left leg
    n_r = jnp.stack([r_dir[1], -r_dir[0]])  # ... and right of the right leg

    # polygon Q = rect / tau ⊕ cone
    a = verts * inv_tau
    a_next = jnp.roll(a, -1, axis=0)
    front = (_dot(normals, l_dir) <= 0) & (_dot(normals, r_dir) <= 0)
    a_l, a_r = a[i_l], a[i_r]
    # inside Q: behind every boundary line
    inside = ((_dot(n_l, vel - a_l) <= 0) & (_dot(n_r, vel - a_r) <= 0)
              & jnp.all(jnp.where(front, _dot(normals, vel - a) <= 0, True)))
    # nearest point on each boundary feature
    q_l = a_l + jnp.maximum(_dot(vel - a_l, l_dir), 0.0) * l_dir
    q_r = a_r + jnp.maximum(_dot(vel - a_r, r_dir), 0.0) * r_dir
    e = a_next - a
    e2 = _dot(e, e)
    t = jnp.clip(_dot(vel - a, e) / jnp.where(e2 > 0, e2, 1.0), 0.0, 1.0)
    q_e = a + t[:, None] * e
    cand = jnp.concatenate([q_l[None], q_r[None], q_e], 0)  # (6, 2)
    cand_n = jnp.concatenate([n_l[None], n_r[None], normals], 0)
    dist = jnp.sqrt(_dot(vel - cand, vel - cand))
    dist = jnp.where(jnp.concatenate([jnp.array([True, True]), front]), dist, jnp.inf)
    k = jnp.argmin(dist)
    q = cand[k]
    dq = dist[k]
    n = jnp.where(~inside & (dq > 1e-9), (vel - q) / jnp.where(dq > 0, dq, 1.0), cand_n[k])
    point_vo = q + (rho * inv_tau) * n
    dir_vo = _perp_right(n)

    point = jnp.where(collide, point_col, point_vo)
    direction = jnp.where(collide, dir_col, dir_vo)
    return point, direction


# ------------------------------------------------------------------------------------------
# trackable-velocity polygon (NH-ORCA)

def trackable_speed(theta, v_max, w_max, epsilon, T):
    """Vmax(theta): largest holonomic speed at relative angle theta trackable within epsilon."""
    a = jnp.abs(theta)
    t_eff = jnp.maximum(T, a / w_max)
    half_sin = jnp.sin(a / 2)
    b_err = jnp.where(half_sin > 1e-9, epsilon / (t_eff * jnp.where(half_sin > 1e-9, half_sin, 1.0)), jnp.inf)
    # v <= v_max with v = V_H x / tan x, x = theta / 2 (2 (1 - cos) written as 4 sin^2: no cancellation)
    x = a / 2
    b_v = jnp.where(jnp.cos(x) > 1e-9, v_max * jnp.tan(x) / jnp.where(x > 1e-6, x, 1.0), jnp.inf)
    b_v = jnp.where(x > 1e-6, b_v, v_max)
    return jnp.minimum(jnp.minimum(b_err, b_v), v_max)


def kinematic_polygon(yaw, v_max, w_max, cfg: OrcaConfig):
    """Vertices (kin_edges, 2) of the trackable-velocity polygon in the world frame (CCW)."""
    th = 2 * jnp.pi * jnp.arange(cfg.kin_edges) / cfg.kin_edges
    th = jnp.where(th > jnp.pi, th - 2 * jnp.pi, th)
    rad = trackable_speed(th, v_max, w_max, cfg.epsilon, cfg.T)
    ang = yaw + th
    return rad[:, None] * jnp.stack([jnp.cos(ang), jnp.sin(ang)], -1)


def kinematic_lines(yaw, v_max, w_max, cfg: OrcaConfig):
    """The polygon's edges as RVO2 lines (allowed side = inside): (points, directions)."""
    v = kinematic_polygon(yaw, v_max, w_max, cfg)
    d = jnp.roll(v, -1, axis=0) - v
    return v, d / jnp.sqrt(_dot(d, d))[:, None]


# ------------------------------------------------------------------------------------------
# RVO2 linear programs over fixed slots

def _violation(points, dirs, result):
    return _det(dirs, points - result)


def linear_program1(points, dirs, mask, line_no, radius, opt, direction_opt: bool):
    """Optimise on line ``line_no`` subject to the masked lines before it and the circle.

    Returns (ok, result). points/dirs (N, 2), mask (N,), line_no () int.
    """
    p = points[line_no]
    d = dirs[line_no]
    dot = _dot(p, d)
    # RVO2 writes dot^2 + r^2 - |p|^2; with |d| = 1 that is r^2 - det(d, p)^2, which does not
    # cancel for far-away points (collision lines have |p| ~ r / time_step)
    off = _det(d, p)
    disc = radius * radius - off * off
    ok = disc >= 0
    sq = jnp.sqrt(jnp.maximum(disc, 0.0))
    t_left = -dot - sq
    t_right = -dot + sq
    before = mask & (jnp.arange(points.shape[0]) < line_no)
    denom = _det(d[None], dirs)
    numer = _det(dirs, p[None] - points)
    parallel = jnp.abs(denom) <= RVO_EPSILON
    ok &= ~jnp.any(before & parallel & (numer < 0))
    t = numer / jnp.where(parallel, 1.0, denom)
    bound_r = before & ~parallel & (denom >= 0)
    bound_l = before & ~parallel & (denom < 0)
    t_right = jnp.minimum(t_right, jnp.min(jnp.where(bound_r, t, jnp.inf)))
    t_left = jnp.maximum(t_left, jnp.max(jnp.where(bound_l, t, -jnp.inf)))
    ok &= ~(t_left > t_right)
    if direction_opt:
        tt = jnp.where(_dot(opt, d) > 0, t_right, t_left)
    else:
        tp = _dot(d, opt - p)
        tt = jnp.where(tp < t_left, t_left, jnp.where(tp > t_right, t_right, tp))
    return ok, p + tt * d


def _first(flags):
    """(any, index of the first True) of a boolean vector."""
    return jnp.any(flags), jnp.argmax(flags).astype(jnp.int32)


def linear_program2(points, dirs, mask, radius, opt, direction_opt: bool = False):
    """RVO2's linearProgram2 over slots. Returns (result (2,), fail) with fail = N on success,
    else the slot of the line on which it failed (the result then satisfies the lines before).

    The loop jumps from one violated line to the next (the carry holds the next one), so it runs
    once per LP1 call; under ``vmap`` it runs as often as the busiest program of the batch."""
    n = points.shape[0]
    if direction_opt:
        res0 = opt * radius
    else:
        n2 = _dot(opt, opt)
        big = n2 > radius * radius
        res0 = jnp.where(big, opt / jnp.sqrt(jnp.where(big, n2, 1.0)) * radius, opt)
    if n == 0:
        return res0, jnp.array(0, jnp.int32)
    idx = jnp.arange(n)

    def violated_from(i, res):
        return _first(mask & (idx >= i) & (_violation(points, dirs, res) > 0))

    def cond(c):
        return c[1]

    def body(c):
        res, _, j, fail = c
        ok, new = linear_program1(points, dirs, mask, j, radius, opt, direction_opt)
        res = jnp.where(ok, new, res)
        fail = jnp.where(ok, fail, j)
        more, nxt = violated_from(j + 1, res)
        return res, more & ok, nxt, fail

    more, j0 = violated_from(0, res0)
    res, _, _, fail = lax.while_loop(cond, body, (res0, more, j0, jnp.array(n, jnp.int32)))
    return res, fail


def linear_program3(points, dirs, mask, hard, begin, radius, result):
    """RVO2's linearProgram3: from slot ``begin`` on, minimise the largest violation of the soft
    lines, keeping the hard lines (``hard`` slots must precede all soft slots, as RVO2's
    obstacle lines precede its agent lines). Runs once per re-solve (none when ``begin = N``)."""
    n = points.shape[0]
    if n == 0:
        return result
    idx = jnp.arange(n)
    soft = mask & ~hard

    def project(i, live):
        pi, di = points[i], dirs[i]
        det_ = _det(di[None], dirs)
        parallel = jnp.abs(det_) <= RVO_EPSILON
        same = _dot(di[None], dirs) > 0
        num = _det(dirs, pi[None] - points)
        pt = jnp.where(parallel[:, None], 0.5 * (pi[None] + points),
                       pi[None] + (num / jnp.where(parallel, 1.0, det_))[:, None] * di[None])
        dr = _safe_normalize(dirs - di[None], dirs)
        use = soft & (idx < i) & ~(parallel & same)
        p2 = jnp.where(hard[:, None], points, pt)
        d2 = jnp.where(hard[:, None], dirs, dr)
        m2 = ((mask & hard) | use) & live  # a finished program (under vmap) does no inner work
        return p2, d2, m2

    def candidate_from(i, res, dist):
        return _first(mask & (idx >= i) & (_violation(points, dirs, res) > dist))

    def cond(c):
        return c[2]

    def body(c):
        res, dist, live, j = c
        p2, d2, m2 = project(j, live)
        opt = jnp.stack([-dirs[j, 1], dirs[j, 0]])
        new, fail = linear_program2(p2, d2, m2, radius, opt, True)
        res = jnp.where(fail < n, res, new)
        dist = _det(dirs[j], points[j] - res)
        more, nxt = candidate_from(j + 1, res, dist)
        return res, dist, more, nxt

    dist0 = jnp.array(0.0, result.dtype)
    more, j0 = candidate_from(jnp.asarray(begin, jnp.int32), result, dist0)
    res, _, _, _ = lax.while_loop(cond, body, (result, dist0, more, j0))
    return res


def solve_orca_lp(points, dirs, mask, hard, radius, pref):
    """LP2, then LP3 from the failing line (a no-op when LP2 succeeded). Returns (v, fail)."""
    res, fail = linear_program2(points, dirs, mask, radius, pref, False)
    res = linear_program3(points, dirs, mask, hard, fail, radius, res)
    return res, fail


# ------------------------------------------------------------------------------------------
# holonomic ORCA (RVO2-equivalent, no obstacles): used for the reference comparison

def _neighbors(pos, i, k, neighbor_dist):
    """Indices (k,) of agent i's k nearest other agents, nearest first, and their mask."""
    d = pos - pos[i]
    d2 = _dot(d, d)
    d2 = jnp.where(jnp.arange(pos.shape[0]) == i, jnp.inf, d2)
    neg, nb = lax.top_k(-d2, k)
    return nb, (-neg) < neighbor_dist * neighbor_dist


def holonomic_orca(pos, vel, pref_vel, radius, tau, max_speed, neighbor_dist, max_neighbors: int,
                   time_step):
    """One RVO2 ``doStep`` velocity computation for A holonomic agents without obstacles.

    pos, vel, pref_vel (A, 2); radius, tau, max_speed, neighbor_dist scalars or (A,).
    Returns (new_vel (A, 2), points (A, K, 2), dirs (A, K, 2), mask (A, K), fail (A,)) with
    K = min(max_neighbors, A - 1); line k of agent i is against its k-th nearest neighbour;
    fail = K where linear program 2 succeeded, else the line it failed on (then LP3 ran).
    """
    pos, vel, pref_vel = jnp.asarray(pos), jnp.asarray(vel), jnp.asarray(pref_vel)
    a = pos.shape[0]
    k = min(max_neighbors, a - 1)
    b = lambda x: jnp.broadcast_to(jnp.asarray(x, pos.dtype), (a,))
    radius, tau, max_speed, neighbor_dist = b(radius), b(tau), b(max_speed), b(neighbor_dist)
    inv_dt = 1.0 / jnp.asarray(time_step, pos.dtype)

    def one(i):
        if k == 0:
            z = jnp.zeros((0, 2), pos.dtype)
            res, fail = solve_orca_lp(z, z, jnp.zeros(0, bool), jnp.zeros(0, bool), max_speed[i], pref_vel[i])
            return res, z, z, jnp.zeros(0, bool), fail
        nb, m = _neighbors(pos, i, k, neighbor_dist[i])
        pt, dr = agent_orca_lines(pos[nb] - pos[i], vel[i] - vel[nb], vel[i], radius[i] + radius[nb],
                                  1.0 / tau[i], inv_dt, 0.5)
        pt = jnp.where(m[:, None], pt, 0.0)
        dr = jnp.where(m[:, None], dr, jnp.array([1.0, 0.0], pos.dtype))
        res, fail = solve_orca_lp(pt, dr, m, jnp.zeros(k, bool), max_speed[i], pref_vel[i])
        return res, pt, dr, m, fail

    return jax.vmap(one)(jnp.arange(a))


# ------------------------------------------------------------------------------------------
# NH-ORCA

def preferred_velocity(pos, goal, v_max, slow_radius):
    """Towards the goal at v_max, slowing linearly within ``slow_radius`` of it."""
    d = goal - pos
    dist = jnp.sqrt(_dot(d, d))
    speed = v_max * jnp.minimum(1.0, dist / slow_radius)
    return jnp.where((dist > 1e-9)[..., None], d / jnp.where(dist > 1e-9, dist, 1.0)[..., None], 0.0) * speed[..., None]


def tracking_control(v_h, yaw, v_max, w_max, T, fallback_dir=None):
    """NH-ORCA tracking controller: holonomic velocity (..., 2) -> [v, w] (..., 2)."""
    speed = jnp.sqrt(_dot(v_h, v_h))
    ang = jnp.arctan2(v_h[..., 1], v_h[..., 0])
    moving = speed > 1e-4
    if fallback_dir is not None:
        fb_ok = _dot(fallback_dir, fallback_dir) > 1e-12
        ang_fb = jnp.arctan2(fallback_dir[..., 1], fallback_dir[..., 0])
        ang = jnp.where(moving, ang, jnp.where(fb_ok, ang_fb, yaw))
    else:
        ang = jnp.where(moving, ang, yaw)
    th = jnp.arctan2(jnp.sin(ang - yaw), jnp.cos(ang - yaw))
    w = jnp.clip(th / T, -w_max, w_max)
    x = th / 2
    small = jnp.abs(x) < 1e-4
    factor = jnp.where(small, 1.0 - x * x / 3.0, x / jnp.tan(jnp.where(small, 1.0, x)))
    v = jnp.clip(speed * factor, 0.0, v_max)
    return jnp.stack([v, w], -1)


def _scrambled_order(n: int):
    """A fixed permutation of 0..n-1 by a stride ~0.38 n coprime with n. The optimum of LP2 does not
    depend on the order of the (hard) kinematic lines, but in polygon order the incremental LP
    walks around the polygon edge by edge; a scrambled order needs fewer LP1 re-solves
    (measured: at most 9-10 instead of 13 for 640 random robots)."""
    s = max(1, round(0.38 * n))
    while math.gcd(s, n) != 1:
        s += 1
    return jnp.asarray([(k * s) % n for k in range(n)], jnp.int32)


def orca_holonomic_velocity(pos, yaw, vel_xy, goal, active, obstacles: Obstacles, agent_radius, v_max,
                            w_max, cfg: OrcaConfig = OrcaConfig(), pref=None):
    """NH-ORCA's holonomic velocity v_H (A, 2) (before the tracking controller), v_pref (A, 2), and
    the forward-speed cap (A,) of ``forward_clip`` (v_max when it is off). ``pref`` (A, 2), if
    given, replaces the straight-to-the-goal preferred velocity (e.g. a planner's; the right-hand
    bias still turns it)."""
    cfg.validate()
    pos = jnp.asarray(pos)
    dtype = pos.dtype
    a = pos.shape[0]
    m_all = obstacles.pos.shape[0]
    k = min(cfg.max_neighbors, a - 1)
    mo = min(cfg.max_obstacles, m_all)
    ne = cfg.kin_edges
    radius = jnp.asarray(agent_radius, dtype)
    r_eff = radius + cfg.epsilon
    v_max = jnp.asarray(v_max, dtype)
    w_max = jnp.asarray(w_max, dtype)
    active = jnp.asarray(active, bool)
    vel_eff = jnp.where(active[:, None], vel_xy, 0.0)
    pref = preferred_velocity(pos, goal, v_max, cfg.slow_radius) if pref is None else jnp.asarray(pref, dtype)
    if a > 1 and cfg.right_hand_bias != 0.0:
        dd = pos[:, None, :] - pos[None, :, :]
        near = (_dot(dd, dd) < cfg.right_hand_dist ** 2) & active[None, :] & ~jnp.eye(a, dtype=bool)
        ang = jnp.where(jnp.any(near, axis=1), -cfg.right_hand_bias, 0.0)
        pref = _rot(pref, jnp.cos(ang), jnp.sin(ang))
    inv_tau = 1.0 / cfg.tau
    inv_tau_o = 1.0 / cfg.tau_obst
    inv_dt = 1.0 / cfg.time_step
    e1 = jnp.array([1.0, 0.0], dtype)
    hard = jnp.arange(mo + ne + k) < mo + ne
    kin_order = _scrambled_order(ne)

    def one(i):
        v = vel_eff[i]
        pts, drs, msk = [], [], []
        if mo > 0:
            clr = footprint_clearance(pos[i], obstacles)
            clr = jnp.where(obstacles.valid, clr, jnp.inf)
            neg, oi = lax.top_k(-clr, mo)
            om = (-neg) < cfg.tau_obst * v_max + r_eff
            rel = obstacles.pos[oi] - pos[i]
            op, od = jax.vmap(obstacle_orca_line, (0, 0, 0, 0, None, None, None))(
                rel, obstacles.yaw[oi], obstacles.half[oi], obstacles.radius[oi], r_eff, v, inv_tau_o)
            pts.append(jnp.where(om[:, None], op, 0.0))
            drs.append(jnp.where(om[:, None], od, e1))
            msk.append(om)
        kp, kd = kinematic_lines(yaw[i], v_max, w_max, cfg)
        kp, kd = kp[kin_order], kd[kin_order]
        pts.append(kp)
        drs.append(kd)
        msk.append(jnp.ones(ne, bool))
        if k > 0:
            nb, am = _neighbors(pos, i, k, cfg.neighbor_dist)
            resp = jnp.where(active[nb], 0.5, 1.0)
            ap, ad = agent_orca_lines(pos[nb] - pos[i], v - vel_eff[nb], v, 2 * r_eff, inv_tau, inv_dt, resp)
            pts.append(jnp.where(am[:, None], ap, 0.0))
            drs.append(jnp.where(am[:, None], ad, e1))
            msk.append(am)
        p = jnp.concatenate(pts, 0)
        d = jnp.concatenate(drs, 0)
        m = jnp.concatenate(msk, 0)
        res, _ = solve_orca_lp(p, d, m, hard, v_max, pref[i])
        # the largest forward speed whose actual velocity v * heading keeps every obstacle line
        cap = v_max
        if mo > 0 and cfg.forward_clip:
            heading = jnp.stack([jnp.cos(yaw[i]), jnp.sin(yaw[i])])
            nrm = jnp.stack([-od[:, 1], od[:, 0]], -1)  # allowed side of each line
            towards = _dot(nrm, heading[None])  # < 0: driving ahead approaches that obstacle
            # n . b <= 0 (v = 0 keeps every line), plus the approach speed that would use up the
            # clearance left above forward_clip_margin within tau_obst
            slack = jnp.maximum(-neg - radius - cfg.forward_clip_margin, 0.0) / cfg.tau_obst
            room = _dot(nrm, op) - slack
            lim = jnp.where(om & (towards < 0), room / jnp.where(towards < 0, towards, -1.0), jnp.inf)
            cap = jnp.minimum(cap, jnp.maximum(jnp.min(lim), 0.0))
        return res, cap

    v_h, cap = jax.vmap(one)(jnp.arange(a))
    v_h = jnp.where(active[:, None], v_h, 0.0)
    return v_h, pref, cap


def orca_command(pos, yaw, vel_xy, goal, active, obstacles: Obstacles, agent_radius, v_max, w_max,
                 cfg: OrcaConfig = OrcaConfig(), pref=None):
    """NH-ORCA commands [v, w] (A, 2) for A differential-drive robots.

    pos (A, 2), yaw (A,), vel_xy (A, 2) world-frame current velocities, goal (A, 2), active (A,)
    bool (inactive robots are static disks that the others avoid; their command is 0),
    obstacles: the static footprints; agent_radius, v_max, w_max: the robot and its limits;
    pref (A, 2): a preferred velocity to use instead of the straight line to the goal (None).
    """
    v_h, pref, cap = orca_holonomic_velocity(pos, yaw, vel_xy, goal, active, obstacles, agent_radius, v_max,
                                             w_max, cfg, pref)
    cmd = tracking_control(v_h, jnp.asarray(yaw), v_max, w_max, cfg.T, fallback_dir=pref)
    cmd = cmd.at[:, 0].set(jnp.minimum(cmd[:, 0], cap))
    return jnp.where(jnp.asarray(active, bool)[:, None], cmd, 0.0)
