"""Conditional work that stays cheap under ``jax.vmap``.

Under ``vmap`` a ``lax.cond`` with a batched predicate becomes a ``select``: both branches run
for every batch element on every call. The environment has two such branches that are rare
but costly (the scene re-draw at truncation and the re-spawn / new-goal draws), so a plain
``jax.vmap(env.step)`` would compute them on every step. The two helpers here behave like
``lax.cond`` on one environment, and under ``vmap`` hoist the condition out of the batch:
the costly branch runs (for the whole batch) only on calls where some element needs it.

* ``lazy_where(pred, fn, old, *args)``: ``fn(*args)`` where ``pred``, else ``old``.
* ``cond_any(pred, f_true, f_false, *args)``: ``lax.cond`` per element; batched, ``f_true``
  for every element when any ``pred`` is set. Only valid where ``f_true`` and ``f_false`` agree
  on the elements whose ``pred`` is False (e.g. an exact but slower path).
"""
from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
from jax.custom_batching import custom_vmap


def tree_where(pred: jax.Array, new: Any, old: Any) -> Any:
    """Leaf-wise ``jnp.where(pred, new, old)``, ``pred`` broadcast over each leaf's trailing axes."""
    def sel(n, o):
        p = jnp.reshape(pred, jnp.shape(pred) + (1,) * (jnp.ndim(o) - jnp.ndim(pred)))
        return jnp.where(p, n, o)
    return jax.tree.map(sel, new, old)


def _broadcast(axis_size: int, args: Any, batched: Any) -> Any:
    return jax.tree.map(lambda x, b: x if b else jnp.broadcast_to(x, (axis_size,) + jnp.shape(x)), args, batched)


def lazy_where(pred: jax.Array, fn: Callable, old: Any, *args: Any) -> Any:
    """``tree_where(pred, fn(*args), old)`` with ``fn`` evaluated only when needed.

    ``pred`` is a scalar bool for one element; ``fn(*args)`` has the structure of ``old``.
    Under ``vmap`` ``fn`` runs vmapped inside one ``lax.cond(any(pred))``.
    """
    @custom_vmap
    def f(pred, old, args):
        return jax.lax.cond(pred, lambda: fn(*args), lambda: old)

    @f.def_vmap
    def rule(axis_size, in_batched, pred, old, args):
        pred, old, args = _broadcast(axis_size, (pred, old, args), tuple(in_batched))
        new = jax.lax.cond(jnp.any(pred), lambda: tree_where(pred, jax.vmap(lambda a: fn(*a))(args), old),
                           lambda: old)
        return new, jax.tree.map(lambda _: True, old)

    return f(pred, old, args)


def cond_any(pred: jax.Array, f_true: Callable, f_false: Callable, *args: Any) -> Any:
    """``lax.cond(pred, f_true, f_false, *args)``; under ``vmap`` ``f_true`` for the whole batch
    whenever any element's ``pred`` is set (so ``f_true`` must equal ``f_false`` where ``pred``
    is False)."""
    @custom_vmap
    def f(pred, args):
        return jax.lax.cond(pred, f_true, f_false, *args)

    @f.def_vmap
    def rule(axis_size, in_batched, pred, args):
        pred, args = _broadcast(axis_size, (pred, args), tuple(in_batched))
        out = jax.lax.cond(jnp.any(pred), lambda a: jax.vmap(lambda x: f_true(*x))(a),
                           lambda a: jax.vmap(lambda x: f_false(*x))(a), args)
        return out, jax.tree.map(lambda _: True, out)

    return f(pred, args)
