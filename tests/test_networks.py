"""Tests of lstp_jax.networks (SPEC §7): parameter counts, layer shapes, outputs, jit, batching."""
from __future__ import annotations

import math

import flax
import flax.linen as nn
import flax.traverse_util
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lstp_jax.config import preset
from lstp_jax.networks import (POLICIES, GRU, LastFrameAttention, command_from_action, encode_ranges, init_params,
                               make_network, network_kwargs, param_count)

B = 8  # one batch size for every jitted call (as in test_export): each net compiles once


def _dense(i, o):
    return {"kernel": (i, o), "bias": (o,)}


def _gru(i, h=256):
    return {"wi": (i, 3 * h), "bi": (3 * h,), "wh": (h, 3 * h), "bhn": (h,)}


_HEAD = {
    "actor": {"dense_0": _dense(512, 256), "dense_1": _dense(256, 128), "dense_2": _dense(128, 2)},
    "critic": {"dense_0": _dense(512, 256), "dense_1": _dense(256, 128), "dense_2": _dense(128, 1)},
    "state_enc": _dense(4, 256),
    "state_res": _dense(256, 256),
    "log_std": (2,),
}
_ATTN = {"attention": {"query": {"kernel": (256, 4, 64), "bias": (4, 64)},
                       "key": {"kernel": (256, 4, 64), "bias": (4, 64)},
                       "value": {"kernel": (256, 4, 64), "bias": (4, 64)},
                       "out": {"kernel": (4, 64, 256), "bias": (256,)}}}
EXPECTED_SHAPES = {
    "lstp": {**_HEAD, **_ATTN, "gru_0": _gru(130), "gru_1": _gru(256)},
    "gru": {**_HEAD, "gru_0": _gru(130), "gru_1": _gru(256)},
    "linear": {**_HEAD, **_ATTN, "frame_0": _dense(130, 256), "frame_1": _dense(256, 256)},
    "cnn": {"conv_0": {"kernel": (5, 5, 32), "bias": (32,)},  # (k, C_in, C_out)
            "conv_1": {"kernel": (3, 32, 32), "bias": (32,)},
            "dense_0": _dense(31 * 32, 256),  # 130 -> 63 -> 31 positions
            "dense_1": _dense(256 + 4, 128),
            "actor": _dense(128, 2), "critic": _dense(128, 1), "log_std": (2,)},
}


@pytest.fixture(scope="module")
def nets():
    out = {}
    for i, name in enumerate(POLICIES):
        net = make_network(name)
        params = init_params(net, jax.random.key(i))
        out[name] = (net, params, jax.jit(net.apply))
    return out


@pytest.fixture(scope="module")
def inputs():
    rng = np.random.default_rng(0)
    scans = rng.uniform(0.0, 4.0, (B, 5, 130)).astype(np.float32)
    state = np.stack([rng.uniform(0.01, 4.0, B), rng.uniform(-math.pi, math.pi, B),
                      rng.uniform(0.0, 1.0, B), rng.uniform(-math.pi, math.pi, B)], 1).astype(np.float32)
    return scans, state


def test_lstp_param_count_vs_original():
    # PyTorch (original): 1,351,813. Flax GRUCell equations have 4 bias vectors per GRU layer
    # instead of PyTorch's 6 (b_hr, b_hz are redundant with b_ir, b_iz): 2 layers x 2 x 256 fewer.
    gru = (130 * 768 + 768 + 256 * 768 + 256) + (256 * 768 + 768 + 256 * 768 + 256)
    attn = 3 * (256 * 256 + 256) + (256 * 256 + 256)
    state = (4 * 256 + 256) + (256 * 256 + 256)
    actor = (512 * 256 + 256) + (256 * 128 + 128) + (128 * 2 + 2)
    critic = (512 * 256 + 256) + (256 * 128 + 128) + (128 * 1 + 1)
    ours = gru + attn + state + actor + critic + 2
    assert ours == 1_350_789 == 1_351_813 - 2 * 2 * 256
    params = jax.eval_shape(lambda: init_params(make_network("lstp"), jax.random.key(0)))
    assert param_count(params) == 1_350_789


def test_param_counts_all():
    counts = {n: param_count(jax.eval_shape(lambda n=n: init_params(make_network(n), jax.random.key(0))))
              for n in POLICIES}
    gru_enc = 297_472 + 394_240
    assert counts["gru"] == 1_350_789 - 263_168
    assert counts["linear"] == 1_350_789 - gru_enc + (130 * 256 + 256) + (256 * 256 + 256)
    assert counts["cnn"] == (5 * 5 * 32 + 32) + (3 * 32 * 32 + 32) + (992 * 256 + 256) \
        + (260 * 128 + 128) + 258 + 129 + 2


@pytest.mark.parametrize("name", POLICIES)
def test_layer_shapes(nets, name):
    _, params, _ = nets[name]
    shapes = _shapes(params["params"])
    assert shapes == EXPECTED_SHAPES[name]
    assert set(params) == {"params"}


def _shapes(d):
    return {k: _shapes(v) for k, v in d.items()} if hasattr(d, "items") else tuple(d.shape)


@pytest.mark.parametrize("name", POLICIES)
def test_outputs_shapes_finite_jit(nets, inputs, name):
    net, params, apply = nets[name]
    mean, log_std, value = apply(params, *inputs)
    assert mean.shape == (B, 2) and log_std.shape == (2,) and value.shape == (B,)
    assert mean.dtype == jnp.float32 and value.dtype == jnp.float32
    for x in (mean, log_std, value):
        assert np.all(np.isfinite(np.asarray(x)))
    np.testing.assert_array_equal(np.asarray(log_std), 0.0)  # learned, initialised to 0
    # extreme but valid inputs stay finite
    z = apply(params, np.zeros((B, 5, 130), np.float32), np.zeros((B, 4), np.float32))
    assert all(np.all(np.isfinite(np.asarray(x))) for x in z)


@pytest.mark.parametrize("name", POLICIES)
def test_batch_independence(nets, inputs, name):
    _, params, apply = nets[name]
    scans, state = inputs
    m1, _, v1 = apply(params, scans, state)
    scans2, state2 = scans.copy(), state.copy()
    scans2[1:] = np.random.default_rng(5).uniform(0, 4, scans2[1:].shape)
    state2[1:] = state2[1:][::-1] * 0.5
    m2, _, v2 = apply(params, scans2, state2)
    np.testing.assert_allclose(np.asarray(m2)[0], np.asarray(m1)[0], atol=1e-6)
    np.testing.assert_allclose(np.asarray(v2)[0], np.asarray(v1)[0], atol=1e-6)
    assert not np.allclose(np.asarray(m2)[1:], np.asarray(m1)[1:], atol=1e-7)


@pytest.mark.parametrize("name", POLICIES)
def test_every_frame_and_state_matters(nets, inputs, name):
    _, params, apply = nets[name]
    scans, state = inputs
    _, _, v0 = apply(params, scans, state)
    s2 = scans.copy()
    s2[:, 0] = 4.0 - s2[:, 0]  # change the oldest frame only
    _, _, v1 = apply(params, s2, state)
    assert np.all(np.abs(np.asarray(v1) - np.asarray(v0)) > 1e-7)
    st2 = state.copy()
    st2[:, 1] *= -1.0
    _, _, v2 = apply(params, scans, st2)
    assert np.all(np.abs(np.asarray(v2) - np.asarray(v0)) > 1e-7)


def test_normalisation_scales(nets, inputs):
    """Scaling the inputs and the matching normalisation attributes together changes nothing."""
    _, params, apply = nets["lstp"]
    scans, state = inputs
    ref = apply(params, scans, state)
    net2 = make_network("lstp", max_range=8.0, goal_clip=2.0, v_max=0.5, w_max=2.0)
    state2 = state * np.array([0.5, 1.0, 0.5, 2.0 / math.pi], np.float32)
    out = jax.jit(net2.apply)(params, scans * 2.0, state2)
    for a, b in zip(out, ref):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-5)
    kw = network_kwargs(preset("single-30"))
    assert kw == dict(max_range=4.0, goal_clip=4.0, v_max=1.0, w_max=math.pi)


def test_log_range_encoding_against_math_log():
    """``encode_ranges(..., "log")`` against the closed form in float64 ``math.log`` on random ranges
    (below the floor, inside, beyond max range), its end points and its spread of the last centimetres."""
    rng = np.random.default_rng(5)
    r0, R = 0.18, 4.0
    d = np.concatenate([rng.uniform(0.0, 5.0, 400), [0.0, r0, R, 6.0]]).astype(np.float32)
    ref = np.array([min(1.0, math.log(max(x, r0) / r0) / math.log(R / r0)) for x in d.astype(np.float64)])
    got = np.asarray(encode_ranges(jnp.asarray(d), "log", R, r0))
    np.testing.assert_allclose(got, ref, atol=2e-6, rtol=0)
    assert got[-4] == 0.0 and got[-3] == 0.0 and abs(got[-2] - 1.0) < 1e-6 and got[-1] == 1.0
    np.testing.assert_allclose(np.asarray(encode_ranges(jnp.asarray(d), "linear", R, r0)), d / R, rtol=1e-6)
    near = np.asarray(encode_ranges(jnp.array([r0 + 0.01, r0 + 0.05], jnp.float32), "log", R, r0))
    assert (near[1] - near[0]) / (0.04 / R) > 5  # the last 5 cm of clearance: > 5x the linear spread
    with pytest.raises(ValueError, match="unknown range_encoding 'sqrt'"):
        encode_ranges(jnp.asarray(d), "sqrt", R, r0)
    with pytest.raises(ValueError, match="range_floor = 0.0"):
        encode_ranges(jnp.asarray(d), "log", R, 0.0)


@pytest.mark.parametrize("name", ["lstp", "cnn"])
def test_log_encoded_network_reads_the_encoded_ranges(nets, inputs, name):
    """A ``range_encoding="log"`` network on ranges d is the linear network on ranges
    max_range * encode(d): the encoding replaces d / max_range and nothing else; and
    ``network_kwargs`` adds the encoding and the robot radius only when it is not the spec's."""
    _, params, apply = nets[name]
    scans, state = inputs
    net = make_network(name, range_encoding="log", range_floor=0.18)
    out = jax.jit(net.apply)(params, scans, state)
    enc = np.array([[[min(1.0, math.log(max(x, 0.18) / 0.18) / math.log(4.0 / 0.18)) for x in f] for f in b]
                    for b in scans.astype(np.float64)], np.float32)
    ref = apply(params, enc * 4.0, state)
    for a, b in zip(out, ref):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=2e-5)
    assert np.abs(np.asarray(out[0]) - np.asarray(apply(params, scans, state)[0])).max() > 1e-4
    kw = network_kwargs(preset("single-30"), "log")
    assert kw["range_encoding"] == "log" and kw["range_floor"] == preset("single-30").robot.radius
    with pytest.raises(ValueError, match="unknown range_encoding"):
        network_kwargs(preset("single-30"), "inverse")


def test_gru_matches_flax_grucell(nets):
    H = 6
    rng = np.random.default_rng(3)
    x = jnp.asarray(rng.standard_normal((3, 5, 7)), jnp.float32)
    p = {"wi": rng.standard_normal((7, 3 * H)) * 0.5, "bi": rng.standard_normal(3 * H) * 0.5,
         "wh": rng.standard_normal((H, 3 * H)) * 0.5, "bhn": rng.standard_normal(H) * 0.5}
    p = {k: jnp.asarray(v, jnp.float32) for k, v in p.items()}
    cp = {}
    for j, g in enumerate("rzn"):
        cp["i" + g] = {"kernel": p["wi"][:, j * H:(j + 1) * H], "bias": p["bi"][j * H:(j + 1) * H]}
        cp["h" + g] = {"kernel": p["wh"][:, j * H:(j + 1) * H]}
    cp["hn"]["bias"] = p["bhn"]
    cell = nn.GRUCell(H)

    @jax.jit
    def reference(cp, x):
        h = jnp.zeros((3, H))
        outs = []
        for t in range(5):
            h, _ = cell.apply({"params": cp}, h, x[:, t])
            outs.append(h)
        return jnp.stack(outs, 1)

    got = jax.jit(GRU(H).apply)({"params": p}, x)
    assert got.shape == (3, 5, H)
    np.testing.assert_allclose(np.asarray(got), np.asarray(reference(cp, x)), atol=1e-6)
    # each recurrent block is orthogonal, as GRUCell's recurrent_kernel_init
    wh = np.asarray(nets["lstp"][1]["params"]["gru_1"]["wh"])
    for j in range(3):
        w = wh[:, j * 256:(j + 1) * 256]
        np.testing.assert_allclose(w.T @ w, np.eye(256), atol=1e-4)
    assert np.all(np.asarray(nets["lstp"][1]["params"]["gru_0"]["bi"]) == 0)


@pytest.mark.parametrize("dtype,tol", [("float32", 1e-5), ("bfloat16", 3e-2)])
def test_gru_gradient_written_out_matches_autodiff(dtype, tol):
    """gru_sequence's hand-written backward pass against autodiff of the same forward recursion:
    gradients of all four parameters and of the input, random inputs and parameters, T = 5 and
    T = 1 (with bfloat16 matmuls the two round the cotangents differently: a looser tolerance)."""
    from lstp_jax.networks import _gru_forward, gru_sequence
    rng = np.random.default_rng(11)
    for T in (5, 1):
        x = jnp.asarray(rng.standard_normal((24, T, 7)), jnp.float32)
        args = [jnp.asarray(rng.standard_normal(s) * 0.5, jnp.float32) for s in ((7, 18), (18,), (6, 18), (6,))]
        w = jnp.asarray(rng.standard_normal((24, T, 6)), jnp.float32)
        ours = jax.jit(jax.grad(lambda *a: jnp.sum(gru_sequence(*a, dtype) * w), argnums=(0, 1, 2, 3, 4)))
        ref = jax.jit(jax.grad(lambda *a: jnp.sum(_gru_forward(*a, dtype)[0] * w), argnums=(0, 1, 2, 3, 4)))
        np.testing.assert_array_equal(np.asarray(gru_sequence(x, *args, dtype)),
                                      np.asarray(_gru_forward(x, *args, dtype)[0]))
        for name, a, b in zip(("x", "wi", "bi", "wh", "bhn"), ours(x, *args), ref(x, *args)):
            a, b = np.asarray(a), np.asarray(b)
            assert a.shape == b.shape, name
            np.testing.assert_allclose(a, b, atol=tol * np.abs(b).max() + 1e-7, err_msg=f"{name}, T={T}")


@pytest.mark.parametrize("dtype,tol", [("float32", 2e-6), ("bfloat16", 2e-6)])
def test_last_frame_attention_is_flax_multihead_attention(dtype, tol):
    """LastFrameAttention against flax's MultiHeadDotProductAttention with the last frame as the
    only query: the same parameters from the same key, the same outputs and parameter gradients
    (random inputs; with bfloat16 matmuls both sides cast the same operands)."""
    from lstp_jax.networks import mixed_dot_general
    rng = np.random.default_rng(5)
    h = jnp.asarray(rng.standard_normal((16, 5, 32)), jnp.float32)
    ours = LastFrameAttention(4, 32, dtype)
    dg = mixed_dot_general(dtype)
    ref = nn.MultiHeadDotProductAttention(num_heads=4, qkv_features=32, out_features=32,
                                          qkv_dot_general=dg, out_dot_general=dg)
    p_ours = ours.init(jax.random.key(7), h)
    p_ref = ref.init(jax.random.key(7), h[:, -1:], h, h)
    assert jax.tree.structure(p_ours) == jax.tree.structure(p_ref)
    for a, b in zip(jax.tree.leaves(p_ours), jax.tree.leaves(p_ref)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # random (not initial) parameters: zero biases would hide a bias applied in the wrong place
    leaves, tdef = jax.tree.flatten(p_ref)
    keys = jax.random.split(jax.random.key(8), len(leaves))
    p = jax.tree.unflatten(tdef, [0.3 * jax.random.normal(k, x.shape) for k, x in zip(keys, leaves)])
    f_ours = jax.jit(lambda p, h: ours.apply(p, h))
    f_ref = jax.jit(lambda p, h: ref.apply(p, h[:, -1:], h, h)[:, 0])
    out = np.asarray(f_ours(p, h))
    assert out.shape == (16, 32)
    np.testing.assert_allclose(out, np.asarray(f_ref(p, h)), atol=tol * np.abs(out).max())
    w = jnp.asarray(rng.standard_normal((16, 32)), jnp.float32)
    g_ours = jax.grad(lambda p: jnp.sum(f_ours(p, h) * w))(p)
    g_ref = jax.grad(lambda p: jnp.sum(f_ref(p, h) * w))(p)
    scale = max(float(np.abs(np.asarray(b)).max()) for b in jax.tree.leaves(g_ref))
    for (path, a), b in zip(jax.tree_util.tree_flatten_with_path(g_ours)[0], jax.tree.leaves(g_ref)):
        a, b = np.asarray(a), np.asarray(b)
        if jax.tree_util.keystr(path) == "['params']['key']['bias']":
            # exactly zero in exact arithmetic (a key bias adds q . b_k to every logit of a query, and
            # softmax ignores a common shift): both sides are rounding noise at the gradient's scale,
            # whose digits depend on the CPU's summation order
            assert np.abs(a).max() <= tol * 10 * scale and np.abs(b).max() <= tol * 10 * scale
            continue
        np.testing.assert_allclose(a, b, atol=tol * max(np.abs(b).max(), 1e-3) * 10)


def test_make_network_unknown():
    with pytest.raises(ValueError, match="lstp, gru, linear, cnn"):
        make_network("transformer")


def test_command_from_action():
    a = jnp.array([[0.0, 0.0], [100.0, -100.0], [-100.0, 100.0], [0.5, 0.25]])
    v, w = command_from_action(a, 1.0, math.pi)
    np.testing.assert_allclose(np.asarray(v), [0.5, 1.0, 0.0, (math.tanh(0.5) + 1) / 2], atol=1e-6)
    np.testing.assert_allclose(np.asarray(w), [0.0, -math.pi, math.pi, math.pi * math.tanh(0.25)], atol=1e-6)
    v, w = command_from_action(jnp.array([0.0, 1.0]), 0.22, 2.84)
    assert v.shape == () and abs(float(v) - 0.11) < 1e-7 and abs(float(w) - 2.84 * math.tanh(1.0)) < 1e-6


@pytest.mark.parametrize("name", ["lstp", "cnn"])
def test_bfloat16_matmuls_close_to_float32(nets, inputs, name):
    """compute_dtype="bfloat16" (the trainer's default) uses the same parameters and gives the
    float32 outputs, PPO loss and gradient to bfloat16 rounding (~3e-3 relative)."""
    from lstp_jax.ppo import PPOConfig, Transition, ppo_loss
    net32, params, _ = nets[name]
    net16 = make_network(name, compute_dtype="bfloat16")
    scans, state = inputs
    m32, s32, v32 = jax.jit(net32.apply)(params, scans, state)
    m16, s16, v16 = jax.jit(net16.apply)(params, scans, state)
    assert m16.dtype == jnp.float32 and v16.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(m16), np.asarray(m32), atol=2e-3 + 2e-2 * float(jnp.abs(m32).max()))
    np.testing.assert_allclose(np.asarray(v16), np.asarray(v32), atol=2e-2 * (1 + float(jnp.abs(v32).max())))
    k = jax.random.PRNGKey(3)
    batch = Transition(scans=scans, state=state, action=jax.random.normal(k, (B, 2)), logp=jnp.full((B,), -2.0),
                       value=jnp.zeros(B), reward=jnp.zeros(B), done=jnp.zeros(B, bool))
    adv, ret = jax.random.normal(jax.random.fold_in(k, 1), (B,)), jax.random.normal(jax.random.fold_in(k, 2), (B,))
    grad = lambda net: jax.jit(jax.grad(lambda p: ppo_loss(p, net.apply, batch, adv, ret, PPOConfig())[0]))(params)
    g32, g16 = grad(net32), grad(net16)
    rel = optax_rel(g16, g32)
    assert rel < 0.03, rel


def optax_rel(a, b) -> float:
    num = sum(float(jnp.sum((x - y) ** 2)) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))
    den = sum(float(jnp.sum(y ** 2)) for y in jax.tree.leaves(b))
    return math.sqrt(num / den)


def test_compute_dtype_rejects_unknown():
    net = make_network("lstp", compute_dtype="float16")
    with pytest.raises(ValueError, match="compute_dtype"):
        init_params(net, jax.random.key(0))


def test_compute_dtype_auto_follows_the_cpu(monkeypatch, tmp_path):
    """auto: bfloat16 where /proc/cpuinfo lists a native bfloat16 matmul (avx512_bf16 / amx_bf16),
    float32 on an AVX2-only CPU; explicit values pass through."""
    import builtins
    from lstp_jax import networks
    assert networks.resolve_compute_dtype("float32") == "float32"
    assert networks.resolve_compute_dtype("bfloat16") == "bfloat16"
    real_open = builtins.open
    for flags, want in (("fpu sse avx2 fma", "float32"), ("fpu avx2 avx512f avx512_bf16", "bfloat16"),
                        ("fpu avx2 amx_bf16 amx_tile", "bfloat16")):
        fake = tmp_path / "cpuinfo"
        fake.write_text(f"processor\t: 0\nflags\t\t: {flags}\n")
        monkeypatch.setattr(builtins, "open", lambda p, *a, **k: real_open(fake if p == "/proc/cpuinfo" else p, *a, **k))
        assert networks.resolve_compute_dtype("auto") == want, flags
        monkeypatch.setattr(builtins, "open", real_open)


@pytest.mark.parametrize("name", ["lstp", "cnn"])
def test_stall_input_is_one_more_state_entry_read_as_min_of_stall_over_scale_and_one(nets, inputs, name):
    """A ``stall_input`` network has one more input row in the layer that reads the state and
    nothing else new: with that row zero it is the plain network whatever the stall; with it
    non-zero, stalls of 10 s and 60 s read alike (clipped at ``stall_scale``) and 0 s differs.
    A state of the wrong width is refused with a message that names the widths."""
    net0, params0, apply0 = nets[name]
    scans, state = inputs
    net = make_network(name, stall_input=True)
    want = jax.tree_util.tree_map(np.shape, init_params(net, jax.random.key(0)))
    flat0 = flax.traverse_util.flatten_dict(params0)
    flat_want = flax.traverse_util.flatten_dict(want)
    grown = [k for k in flat0 if tuple(np.shape(flat0[k])) != tuple(flat_want[k])]
    assert set(flat0) == set(flat_want) and len(grown) == 1 and flat_want[grown[0]][0] == np.shape(flat0[grown[0]])[0] + 1
    k = grown[0]

    def with_row(row):
        f = dict(flat0)
        f[k] = np.concatenate([np.asarray(flat0[k]), row[None]], 0)
        return flax.traverse_util.unflatten_dict(f)

    apply = jax.jit(net.apply)
    ref = apply0(params0, scans, state)
    stall = lambda s: np.concatenate([state, np.full((len(state), 1), s, np.float32)], 1)  # noqa: E731
    p_zero = with_row(np.zeros(np.shape(flat0[k])[1], np.float32))
    for s in (0.0, 7.0, 60.0):
        for a, b in zip(apply(p_zero, scans, stall(s)), ref):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-6)
    p_row = with_row(np.random.default_rng(1).normal(0, 1, np.shape(flat0[k])[1]).astype(np.float32))
    m10, m60, m0 = (np.asarray(apply(p_row, scans, stall(s))[0]) for s in (10.0, 60.0, 0.0))
    np.testing.assert_allclose(m10, m60, atol=1e-6)
    assert np.abs(m0 - m10).max() > 1e-3
    with pytest.raises(ValueError, match="state has 4 entries per sample; this network reads 5"):
        net.apply(p_row, scans, state)
    with pytest.raises(ValueError, match="state has 5 entries per sample; this network reads 4"):
        net0.apply(params0, scans, stall(1.0))
    assert network_kwargs(preset("single-30"), stall_input=True)["stall_input"] is True
    assert "stall_input" not in network_kwargs(preset("single-30"))
