"""The matmul-shape benchmark's bookkeeping: every dot_general found, scans counted by their length,
FLOPs in closed form (the timings themselves are the benchmark's, not a test's)."""
import jax
import jax.numpy as jnp
import pytest

from benchmarks.matmul_shapes import dot_flops, dot_generals


def test_dot_generals_counts_scan_bodies_and_gradients():
    w = jnp.ones((8, 16))
    v = jnp.ones((16, 4))

    def f(w, x):
        def body(h, _):
            # (3, 8) @ (8, 16), (3, 16) @ (16, 4), (3, 4) @ (4, 16), (3, 16) @ (16, 8)
            return jnp.tanh(h @ w @ v @ v.T @ w.T), None
        h, _ = jax.lax.scan(body, x @ w.T, None, length=5)  # (3, 16) @ (16, 8) outside
        return h.sum()

    x = jnp.ones((3, 16))
    fwd = dot_generals(jax.make_jaxpr(f)(w, x).jaxpr)
    by_shapes = {(k[0], k[1]): n for k, n in fwd.items()}
    assert by_shapes == {((3, 16), (16, 8)): 6, ((3, 8), (8, 16)): 5, ((3, 16), (16, 4)): 5, ((3, 4), (4, 16)): 5}
    # the gradient in w adds, per body step, the four products' input gradients and w's two weight
    # gradients (30 in all), and the outer product's weight gradient: 21 + 30 + 1
    grad = dot_generals(jax.make_jaxpr(jax.grad(f))(w, x).jaxpr)
    assert sum(grad.values()) == 52
    assert grad[((3, 8), (3, 16), (((0,), (0,)), ((), ())), "float32", "float32")] == 6  # w's weight gradients


@pytest.mark.parametrize("lhs,rhs,dn,want", [
    ((512, 256), (256, 768), (((1,), (0,)), ((), ())), 2 * 512 * 256 * 768),
    ((512, 5, 256), (256, 768), (((2,), (0,)), ((), ())), 2 * 512 * 5 * 256 * 768),
    ((512, 5, 4, 64), (512, 5, 256), (((0, 1), (0, 1)), ((), ())), 2 * 2560 * 256 * 256),
    ((7, 3, 4), (7, 4, 5), (((2,), (1,)), ((0,), (0,))), 2 * 7 * 3 * 4 * 5),
])
def test_dot_flops_closed_form(lhs, rhs, dn, want):
    assert dot_flops(lhs, rhs, dn) == want
    x, y = jnp.ones(lhs), jnp.ones(rhs)
    ca = jax.jit(lambda p, q: jax.lax.dot_general(p, q, dn)).lower(x, y).compile().cost_analysis()
    ca = ca[0] if isinstance(ca, (list, tuple)) else ca
    assert float(ca["flops"]) == pytest.approx(want, rel=1e-6)
