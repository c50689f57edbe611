"""Policy networks of SPEC §7 in Flax linen: LSTP-Net and the paper's GRU, Linear and CNN baselines.

Every network is called as ``net.apply(params, scans, state)`` with

* ``scans``: (B, F, N) float32 LiDAR frame stack in metres, oldest frame first
  (F = 5 frames of N = 130 beams by default);
* ``state``: (B, 4) float32 ``[goal_distance, goal_heading, v, w]`` (m, rad, m/s, rad/s);

and returns ``(mean (B, 2), log_std (2,), value (B,))``: the mean of the Gaussian over the
pre-squashing action ``a``, the state-independent learned log standard deviation (initialised
to 0) and the critic's value. ``command_from_action`` maps ``a`` to ``(v, w)`` (SPEC §2).

Input normalisation (done inside every network; the scales are module attributes with the
spec defaults, so an exported policy records them and the numpy runtime repeats them):

====================  ==========================  =================
input                 divided by                  attribute (default)
====================  ==========================  =================
scan ranges           LiDAR max range             ``max_range`` (4 m)
goal distance         goal clip distance          ``goal_clip`` (4 m)
goal heading          pi                          ``heading_scale`` (pi)
linear speed v        v_max                       ``v_max`` (1 m/s)
angular speed w       w_max                       ``w_max`` (pi rad/s)
====================  ==========================  =================

so every input lies in [0, 1] or [-1, 1]. ``network_kwargs(config)`` derives these scales from
an environment ``Config``. ``range_encoding="log"`` (a departure from the paper, off by default)
reads the ranges on a log scale from the body's edge instead (``encode_ranges``).

The GRU is implemented here as an explicit loop over the (static, small) number of frames
with the gate weights of the three gates concatenated (one input projection for all frames at
once, one recurrent matmul per step). Its equations are exactly those of
``flax.linen.GRUCell`` (tested against it)::

    r  = sigmoid(x W_ir + b_ir + h W_hr)
    z  = sigmoid(x W_iz + b_iz + h W_hz)
    n  = tanh(x W_in + b_in + r * (h W_hn + b_hn))
    h' = (1 - z) * n + z * h

with h_0 = 0. Parameters per GRU layer: ``wi`` (in, 3H) = [W_ir | W_iz | W_in], ``bi`` (3H,),
``wh`` (H, 3H) = [W_hr | W_hz | W_hn], ``bhn`` (H,). This avoids depending on the
``flax.linen.RNN`` API, which changed between Flax releases.

Parameter count of LSTP-Net (exact, checked by the tests): **1,350,789**, against the original
PyTorch code's 1,351,813. The difference is 1,024 = 2 layers x 2 bias vectors x 256: a PyTorch
GRU layer has two bias vectors per gate (b_ih and b_hh, 6 x 256), Flax's GRUCell equations have
four (b_ir, b_iz, b_in, b_hn: the b_hr / b_hz of PyTorch are redundant with b_ir / b_iz because
they are simply summed). Everything else has the same count in both::

    GRU layer 1 (Flax)   130*768 + 768 + 256*768 + 256       =   297,472   (PyTorch 297,984)
    GRU layer 2 (Flax)   256*768 + 768 + 256*768 + 256       =   394,240   (PyTorch 394,752)
    attention            3*(256*256 + 256) + (256*256 + 256) =   263,168
    W_enc 4->256         4*256 + 256                         =     1,280
    W_res 256->256       256*256 + 256                       =    65,792
    actor 512-256-128-2  131,328 + 32,896 + 258              =   164,482
    critic 512-256-128-1 131,328 + 32,896 + 129              =   164,353
    log_std                                                  =         2
    total                                                      1,350,789   (PyTorch 1,351,813)

Initialisation: kernels lecun-normal (Flax default), GRU recurrent kernels orthogonal per gate
(as GRUCell), biases zero; the actor's output layer is scaled by 0.01 so that an untrained policy
starts near a = 0 (v = v_max / 2, w = 0), a common PPO choice.

The CNN baseline treats the F frames as channels: Conv1d(F->32, k5, s2) ReLU,
Conv1d(32->32, k3, s2) ReLU (VALID padding: 130 -> 63 -> 31 positions), flatten (31*32 = 992,
position-major as Flax's (B, L, C) layout gives), Dense 256 ReLU, concat the normalised 4-d
state, Dense 128 ReLU, then a linear actor head (2) and a linear critic head (1) on that shared
128-d feature.
"""
from __future__ import annotations

import functools
import math
from typing import Any, Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from . import dynamics

POLICIES = ("lstp", "gru", "linear", "cnn")
"""The policy names accepted by ``make_network``."""

Array = jax.Array


# ------------------------------------------------------------------------------------------
# helpers
# ------------------------------------------------------------------------------------------
def command_from_action(a: Array, v_max: float, w_max: float) -> tuple[Array, Array]:
    """Map a pre-squashing action a (..., 2) to the pair (v, w) (SPEC §2): the same map as
    ``lstp_jax.dynamics.command_from_action`` (one implementation), unstacked.

    ``v = v_max * (tanh(a0) + 1) / 2`` in [0, v_max], ``w = w_max * tanh(a1)`` in [-w_max, w_max].
    """
    c = dynamics.command_from_action(jnp.asarray(a), v_max, w_max)
    return c[..., 0], c[..., 1]


def network_kwargs(config: Any, range_encoding: str = "linear", stall_input: bool = False) -> dict[str, Any]:
    """The normalisation scales of ``make_network`` taken from an environment ``Config``; a
    ``range_encoding`` other than the spec's ``linear`` adds it and its floor, the robot radius;
    ``stall_input`` adds the stall input (``LSTPNet.stall_input``)."""
    if range_encoding not in RANGE_ENCODINGS:
        raise ValueError(f"unknown range_encoding {range_encoding!r}; allowed: {', '.join(RANGE_ENCODINGS)}")
    kw: dict[str, Any] = dict(
        max_range=float(config.lidar.max_range),
        goal_clip=float(config.lidar.goal_clip),
        v_max=float(config.robot.v_max),
        w_max=float(config.robot.w_max),
    )
    if range_encoding != "linear":
        kw.update(range_encoding=range_encoding, range_floor=float(config.robot.radius))
    if stall_input:
        kw.update(stall_input=True)
    return kw


def _stacked_orthogonal(n_blocks: int) -> Callable:
    """Initialiser of an (H, n_blocks*H) kernel: n_blocks independent orthogonal (H, H) blocks."""
    ortho = nn.initializers.orthogonal()

    def init(key, shape, dtype=jnp.float32):
        rows, cols = shape
        assert cols == n_blocks * rows, shape
        keys = jax.random.split(key, n_blocks)
        return jnp.concatenate([ortho(k, (rows, rows), dtype) for k in keys], axis=1)

    return init


def mixed_dot_general(compute_dtype: str) -> Callable | None:
    """A ``lax.dot_general`` that multiplies in ``compute_dtype`` and accumulates in float32.

    ``"float32"`` gives None (Flax's default dot). ``"bfloat16"`` casts both operands to
    bfloat16 and asks for a float32 result: on CPUs with AMX / AVX512-BF16 XLA runs such dots
    several times faster than float32 ones; parameters, activations and everything outside the
    matmuls stay float32 (mixed precision). Relative error of a gradient ~3e-3.
    """
    if compute_dtype == "float32":
        return None
    if compute_dtype != "bfloat16":
        raise ValueError(f"compute_dtype = {compute_dtype!r}; allowed: 'float32', 'bfloat16'")

    def dot_general(lhs, rhs, dimension_numbers, precision=None, preferred_element_type=None, **kw):
        return jax.lax.dot_general(lhs.astype(jnp.bfloat16), rhs.astype(jnp.bfloat16), dimension_numbers,
                                   preferred_element_type=jnp.float32)

    return dot_general


def cpu_has_bf16_matmul() -> bool:
    """Whether this CPU multiplies bfloat16 natively (Linux ``/proc/cpuinfo`` flags ``avx512_bf16``
    or ``amx_bf16``); False where that cannot be read."""
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((line.split(":", 1)[1].split() for line in f if line.startswith("flags")), [])
    except OSError:
        return False
    return "avx512_bf16" in flags or "amx_bf16" in flags


def resolve_compute_dtype(compute_dtype: str) -> str:
    """``"auto"`` -> ``"bfloat16"`` on a GPU / TPU or a CPU with native bfloat16 matmuls, else
    ``"float32"`` (on an AVX2-only CPU bfloat16 is emulated: LSTP-Net's PPO update measured 0.89x
    the float32 one, ``benchmarks/train_throughput.py``); any other value is returned as it is."""
    if compute_dtype != "auto":
        return compute_dtype
    if jax.default_backend() in ("gpu", "tpu"):
        return "bfloat16"
    return "bfloat16" if cpu_has_bf16_matmul() else "float32"


def _matmul(compute_dtype: str) -> Callable:
    """``x @ w`` (x (..., D), w (D, K)) through ``mixed_dot_general(compute_dtype)``."""
    dot = mixed_dot_general(compute_dtype)
    if dot is None:
        return jnp.matmul
    return lambda x, w: dot(x, w, (((x.ndim - 1,), (0,)), ((), ())))


RANGE_ENCODINGS = ("linear", "log")
"""How a network reads its scan ranges (``range_encoding``): ``linear``, d / max_range (SPEC §7,
the paper); ``log``, ``encode_ranges``' log scale from the body's edge (a departure, attempt 32)."""


def encode_ranges(d: Array, encoding: str, max_range: float, range_floor: float) -> Array:
    """Scan ranges d (metres from the robot centre) as the network's input in [0, 1].

    ``linear``: d / max_range. ``log``: log(d / r0) / log(max_range / r0) clipped to [0, 1], with
    r0 = ``range_floor`` (the body radius: no reading of a free robot is shorter). The input's slope
    is 1 / (d log(max_range / r0)), so a centimetre near the body moves it max_range / r0 (~22) times
    as much as a centimetre at max range: at r0 = 0.18 m and 4 m, 1 cm of clearance reads 0.017
    (linear 0.048), 5 cm 0.079 (0.058), 1 m 0.55 (0.25). The numpy runtime (``export.runtime``)
    repeats it."""
    if encoding == "linear":
        return d / max_range
    if encoding == "log":
        if not 0 < range_floor < max_range:
            raise ValueError(f"range_floor = {range_floor} must lie in (0, max_range = {max_range})")
        x = jnp.log(jnp.maximum(d, range_floor) / range_floor) / math.log(max_range / range_floor)
        return jnp.minimum(x, 1.0)
    raise ValueError(f"unknown range_encoding {encoding!r}; allowed: {', '.join(RANGE_ENCODINGS)}")


def _normalise(m: nn.Module, scans: Array, state: Array) -> tuple[Array, Array]:
    """Shared input normalisation of module ``m`` (see the module docstring)."""
    scans = encode_ranges(jnp.asarray(scans, jnp.float32), m.range_encoding, m.max_range, m.range_floor)
    scale = jnp.array([m.goal_clip, m.heading_scale, m.v_max, m.w_max], jnp.float32)
    state = jnp.asarray(state, jnp.float32)
    want = state_dim(m)
    if state.shape[-1] != want:
        raise ValueError(f"state has {state.shape[-1]} entries per sample; this network reads {want} "
                         f"(goal distance, heading, v, w{', stall' if m.stall_input else ''}: ``ppo.flat_inputs``)")
    if m.stall_input:
        return scans, jnp.concatenate([state[..., :4] / scale, jnp.clip(state[..., 4:] / m.stall_scale, 0.0, 1.0)], -1)
    return scans, state / scale


def state_dim(net: Any) -> int:
    """The state entries per sample that ``net`` reads: 4 (SPEC §7), 5 with ``stall_input``."""
    return 5 if getattr(net, "stall_input", False) else 4


def _gru_forward(x: Array, wi: Array, bi: Array, wh: Array, bhn: Array, compute_dtype: str):
    """The GRU recursion over (N, T, D) inputs: (outputs (N, T, H), what the backward pass needs)."""
    H = wh.shape[0]
    mm = _matmul(compute_dtype)
    xi = mm(x, wi) + bi  # (N, T, 3H): input projection of every step at once
    h = jnp.zeros(x.shape[:-2] + (H,), x.dtype)
    hs, rs, zs, ns, hns = [], [], [], [], []
    for t in range(x.shape[-2]):  # T is static and small (5): unrolled
        # h_0 = 0, so the first step's recurrent product is exactly zero: skip its matmul
        hh = jnp.zeros(h.shape[:-1] + (3 * H,), h.dtype) if t == 0 else mm(h, wh)
        r = nn.sigmoid(xi[..., t, :H] + hh[..., :H])
        z = nn.sigmoid(xi[..., t, H:2 * H] + hh[..., H:2 * H])
        hn = hh[..., 2 * H:] + bhn
        n = jnp.tanh(xi[..., t, 2 * H:] + r * hn)
        h = (1.0 - z) * n + z * h
        hs.append(h), rs.append(r), zs.append(z), ns.append(n), hns.append(hn)
    out = jnp.stack(hs, axis=-2)
    return out, (x, wi, wh, out, jnp.stack(rs, -2), jnp.stack(zs, -2), jnp.stack(ns, -2), jnp.stack(hns, -2))


@functools.partial(jax.custom_vjp, nondiff_argnums=(5,))
def gru_sequence(x: Array, wi: Array, bi: Array, wh: Array, bhn: Array, compute_dtype: str = "float32") -> Array:
    """One GRU layer (``GRU``'s equations) over (N, T, D) inputs with h_0 = 0: (N, T, H).

    Its gradient is written out (``_gru_backward``) rather than left to autodiff, which differentiates
    the unrolled loop into one weight-gradient matmul per step: here the recurrent kernel's gradient
    is one (H, N (T-1)) x (N (T-1), 3H) product and the input kernel's one (D, N T) x (N T, 3H), the
    large matmuls a CPU runs at its full rate (tested against autodiff of the same forward)."""
    return _gru_forward(x, wi, bi, wh, bhn, compute_dtype)[0]


def _gru_backward(compute_dtype, res, g_out):
    x, wi, wh, hs, rs, zs, ns, hns = res
    H = wh.shape[0]
    T = x.shape[-2]
    mm = _matmul(compute_dtype)
    dh = jnp.zeros_like(hs[..., 0, :])
    dxi, dhh = [None] * T, [None] * T
    for t in reversed(range(T)):
        g = g_out[..., t, :] + dh  # dL/dh_t
        h_prev = hs[..., t - 1, :] if t > 0 else jnp.zeros_like(g)
        r, z, n, hn = rs[..., t, :], zs[..., t, :], ns[..., t, :], hns[..., t, :]
        dn = g * (1.0 - z) * (1.0 - n * n)  # through tanh: dL/d(n's pre-activation)
        dz = g * (h_prev - n) * z * (1.0 - z)
        dr = dn * hn * r * (1.0 - r)
        dxi[t] = jnp.concatenate([dr, dz, dn], -1)
        dhh[t] = jnp.concatenate([dr, dz, dn * r], -1)
        dh = g * z
        if t > 0:
            dh = dh + mm(dhh[t], wh.T)
    dxi = jnp.stack(dxi, -2)  # (N, T, 3H)
    d_in = dxi.reshape(-1, 3 * H)
    dwi = mm(x.reshape(-1, x.shape[-1]).T, d_in)
    dx = mm(dxi, wi.T)
    dbi = jnp.sum(d_in, 0)
    if T > 1:
        d_rec = jnp.stack(dhh[1:], -2).reshape(-1, 3 * H)
        dwh = mm(hs[..., :-1, :].reshape(-1, H).T, d_rec)
    else:
        dwh = jnp.zeros_like(wh)
    dbhn = sum(jnp.sum(d[..., 2 * H:].reshape(-1, H), 0) for d in dhh)
    return dx, dwi.astype(wi.dtype), dbi, dwh.astype(wh.dtype), dbhn


gru_sequence.defvjp(_gru_forward, _gru_backward)  # forward rule: outputs and residuals


class GRU(nn.Module):
    """One GRU layer over the time axis of (B, T, D) inputs, h_0 = 0; returns (B, T, H).

    Equations and initialisers are those of ``flax.linen.GRUCell`` (module docstring), with the
    three gates' kernels concatenated: ``wi`` (D, 3H), ``bi`` (3H,), ``wh`` (H, 3H), ``bhn`` (H,).
    The recursion is ``gru_sequence``, with its gradient written out.
    """

    features: int
    compute_dtype: str = "float32"

    @nn.compact
    def __call__(self, x: Array) -> Array:
        H = self.features
        wi = self.param("wi", nn.initializers.lecun_normal(), (x.shape[-1], 3 * H))
        bi = self.param("bi", nn.initializers.zeros_init(), (3 * H,))
        wh = self.param("wh", _stacked_orthogonal(3), (H, 3 * H))
        bhn = self.param("bhn", nn.initializers.zeros_init(), (H,))
        lead = x.shape[:-2]
        x3 = x.reshape((-1,) + x.shape[-2:])
        return gru_sequence(x3, wi, bi, wh, bhn, self.compute_dtype).reshape(lead + x.shape[-2:-1] + (H,))


class LastFrameAttention(nn.Module):
    """Multi-head attention of the last frame over all frames: (B, T, H) -> (B, H).

    The same parameters (``query``/``key``/``value``/``out``, initialised alike) and the same
    function as ``flax.linen.MultiHeadDotProductAttention(num_heads, qkv_features=H,
    out_features=H)(h[..., -1:, :], h, h)[..., 0, :]`` (tested against it), written for a single
    query: the scores and the weighted sum of the values are products and sums over the head
    dimension and the T frames, which XLA fuses, instead of the batched (1 x d) @ (d x T) dots of
    the general layer, which XLA:CPU runs as many tiny matmuls."""

    num_heads: int
    features: int
    compute_dtype: str = "float32"

    @nn.compact
    def __call__(self, h: Array) -> Array:
        dg = mixed_dot_general(self.compute_dtype)
        head_dim = self.features // self.num_heads
        dense = lambda name: nn.DenseGeneral(features=(self.num_heads, head_dim), axis=-1,  # noqa: E731
                                             dot_general=dg, name=name)
        q = dense("query")(h[..., -1, :])  # (B, heads, d)
        k = dense("key")(h)  # (B, T, heads, d)
        v = dense("value")(h)
        q = q / jnp.sqrt(head_dim).astype(q.dtype)  # as flax's dot_product_attention_weights
        logits = jnp.sum(q[..., None, :, :] * k, axis=-1)  # (B, T, heads)
        w = jax.nn.softmax(logits, axis=-2)
        x = jnp.sum(w[..., None] * v, axis=-3)  # (B, heads, d)
        return nn.DenseGeneral(features=self.features, axis=(-2, -1), dot_general=dg, name="out")(x)


class MLP(nn.Module):
    """Dense layers with an activation after every layer but the last."""

    features: Sequence[int]
    activation: Callable = nn.elu
    last_kernel_scale: float = 1.0
    compute_dtype: str = "float32"

    @nn.compact
    def __call__(self, x: Array) -> Array:
        for i, f in enumerate(self.features):
            last = i == len(self.features) - 1
            init = nn.initializers.variance_scaling(
                self.last_kernel_scale ** 2 if last else 1.0, "fan_in", "truncated_normal")
            x = nn.Dense(f, kernel_init=init, dot_general=mixed_dot_general(self.compute_dtype),
                         name=f"dense_{i}")(x)
            if not last:
                x = self.activation(x)
        return x


# ------------------------------------------------------------------------------------------
# LSTP-Net and its GRU / Linear ablations
# ------------------------------------------------------------------------------------------
class LSTPNet(nn.Module):
    """LSTP-Net (SPEC §7) and its two ablations, chosen by ``encoder`` / ``attention``.

    * ``encoder="gru"``, ``attention=True``: LSTP-Net (``make_network("lstp")``);
    * ``encoder="gru"``, ``attention=False``: GRU policy, C = H at the last frame;
    * ``encoder="linear"``, ``attention=True``: Linear policy, per-frame Dense 130->256 ELU
      ->256 ELU instead of the GRU.

    Parameters (top-level names): ``gru_0``/``gru_1`` (or ``frame_0``/``frame_1``),
    ``attention`` (query/key/value/out), ``state_enc``, ``state_res``, ``actor``, ``critic``,
    ``log_std``.
    """

    encoder: str = "gru"
    attention: bool = True
    hidden: int = 256
    gru_layers: int = 2
    heads: int = 4
    state_features: int = 256
    mlp: Sequence[int] = (256, 128)
    action_dim: int = 2
    max_range: float = 4.0
    range_encoding: str = "linear"
    """scan input: ``linear`` (SPEC) or ``log`` (``encode_ranges``)"""
    range_floor: float = 0.18
    """r0 of the ``log`` encoding: the robot radius (m)"""
    stall_input: bool = False
    """a fifth state input, ``Observation.stall`` (s without progress to the goal) / ``stall_scale``
    clipped to [0, 1] (not in the paper); the state is then (B, 5)"""
    stall_scale: float = 10.0
    """s of stall that read as 1"""
    goal_clip: float = 4.0
    heading_scale: float = math.pi
    v_max: float = 1.0
    w_max: float = math.pi
    compute_dtype: str = "float32"
    """dtype of the matmuls ("bfloat16": mixed precision, see ``mixed_dot_general``)"""

    @nn.compact
    def __call__(self, scans: Array, state: Array) -> tuple[Array, Array, Array]:
        x, s = _normalise(self, scans, state)
        dg = mixed_dot_general(self.compute_dtype)
        if self.encoder == "gru":
            h = x
            for i in range(self.gru_layers):
                h = GRU(self.hidden, compute_dtype=self.compute_dtype, name=f"gru_{i}")(h)
        elif self.encoder == "linear":
            h = nn.elu(nn.Dense(self.hidden, dot_general=dg, name="frame_0")(x))
            h = nn.elu(nn.Dense(self.hidden, dot_general=dg, name="frame_1")(h))
        else:
            raise ValueError(f"unknown encoder {self.encoder!r}; allowed: 'gru', 'linear'")
        if self.attention:
            c = LastFrameAttention(self.heads, self.hidden, self.compute_dtype, name="attention")(h)
        else:
            c = h[..., -1, :]
        e = nn.Dense(self.state_features, dot_general=dg, name="state_enc")(s)
        sb = nn.Dense(self.state_features, dot_general=dg, name="state_res")(nn.elu(e) + e)
        data = jnp.concatenate([c, sb], axis=-1)
        mean = MLP(tuple(self.mlp) + (self.action_dim,), nn.elu, 0.01, self.compute_dtype, name="actor")(data)
        value = MLP(tuple(self.mlp) + (1,), nn.elu, 1.0, self.compute_dtype, name="critic")(data)[..., 0]
        log_std = self.param("log_std", nn.initializers.zeros_init(), (self.action_dim,))
        return mean, log_std, value


class CNNPolicy(nn.Module):
    """The CNN baseline (Long et al. 2018 / Fan et al. 2020 as adapted by the original code).

    Parameters: ``conv_0``, ``conv_1``, ``dense_0`` (flatten->256), ``dense_1`` (256+4->128),
    ``actor`` (128->2), ``critic`` (128->1), ``log_std``.
    """

    channels: Sequence[int] = (32, 32)
    kernels: Sequence[int] = (5, 3)
    strides: Sequence[int] = (2, 2)
    dense: Sequence[int] = (256, 128)
    action_dim: int = 2
    max_range: float = 4.0
    range_encoding: str = "linear"
    """scan input: ``linear`` (SPEC) or ``log`` (``encode_ranges``)"""
    range_floor: float = 0.18
    """r0 of the ``log`` encoding: the robot radius (m)"""
    stall_input: bool = False
    """a fifth state input, ``Observation.stall`` (s without progress to the goal) / ``stall_scale``
    clipped to [0, 1] (not in the paper); the state is then (B, 5)"""
    stall_scale: float = 10.0
    """s of stall that read as 1"""
    goal_clip: float = 4.0
    heading_scale: float = math.pi
    v_max: float = 1.0
    w_max: float = math.pi
    compute_dtype: str = "float32"
    """dtype of the dense layers' matmuls (the convolutions stay float32)"""

    @nn.compact
    def __call__(self, scans: Array, state: Array) -> tuple[Array, Array, Array]:
        x, s = _normalise(self, scans, state)
        dg = mixed_dot_general(self.compute_dtype)
        x = jnp.swapaxes(x, -1, -2)  # (B, N, F): frames are the channels
        for i, (c, k, st) in enumerate(zip(self.channels, self.kernels, self.strides)):
            x = nn.relu(nn.Conv(c, (k,), strides=(st,), padding="VALID", name=f"conv_{i}")(x))
        x = x.reshape(x.shape[:-2] + (-1,))
        x = nn.relu(nn.Dense(self.dense[0], dot_general=dg, name="dense_0")(x))
        x = jnp.concatenate([x, s], axis=-1)
        x = nn.relu(nn.Dense(self.dense[1], dot_general=dg, name="dense_1")(x))
        mean = nn.Dense(self.action_dim, kernel_init=nn.initializers.variance_scaling(
            1e-4, "fan_in", "truncated_normal"), name="actor")(x)
        value = nn.Dense(1, name="critic")(x)[..., 0]
        log_std = self.param("log_std", nn.initializers.zeros_init(), (self.action_dim,))
        return mean, log_std, value


# ------------------------------------------------------------------------------------------
# factory and utilities
# ------------------------------------------------------------------------------------------
def make_network(name: str, **kwargs: Any) -> nn.Module:
    """The Flax module of policy ``name`` (one of ``POLICIES``); kwargs override attributes."""
    if name == "lstp":
        return LSTPNet(encoder="gru", attention=True, **kwargs)
    if name == "gru":
        return LSTPNet(encoder="gru", attention=False, **kwargs)
    if name == "linear":
        return LSTPNet(encoder="linear", attention=True, **kwargs)
    if name == "cnn":
        return CNNPolicy(**kwargs)
    raise ValueError(f"unknown policy {name!r}; allowed: {', '.join(POLICIES)}")


def init_params(net: nn.Module, key: Array, frames: int = 5, beams: int = 130) -> Any:
    """Initialise ``net``'s parameters for (frames, beams) scans (batch of 1 dummy input).

    The init is jit-compiled: one compilation (which JAX's persistent compilation cache keeps)
    instead of eager initialisers that compile every op for every distinct shape.
    """
    return jax.jit(net.init)(key, jnp.zeros((1, frames, beams), jnp.float32),
                             jnp.zeros((1, state_dim(net)), jnp.float32))


def param_count(params: Any) -> int:
    """Total number of scalars in a parameter pytree."""
    return int(sum(np.prod(np.shape(x)) for x in jax.tree_util.tree_leaves(params)))
