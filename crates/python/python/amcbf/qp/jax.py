"""``amcbf.qp`` as a differentiable JAX function (``jax.custom_vjp`` over ``jax.pure_callback``).

``qp(Q, q, G, h, lower=None, upper=None, norm_bound=None)`` returns ``u*``; ``jax.grad``,
``jax.vjp``, ``jax.jit`` and ``jax.vmap`` work through it (``vmap`` hands the Rust layer the whole
batch at once). The objective depends on ``Q``'s symmetric part only, so ``Q`` is symmetrised
first and its gradient is that of every entry. Computed in float64 (enable ``jax_enable_x64``
to keep float64 outside it); an instance without a solution raises ``amcbf.qp.QpError``, unless
``relax`` asks for the relaxed problem.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from . import QpError, vjp as _vjp, solve as _solve

__all__ = ["qp"]

_BASE = (2, 1, 2, 1, 1, 1, 0)  # dimensions of one instance's Q, q, G, h, lower, upper, norm_bound
_USABLE = ("solved", "inaccurate", "relaxed")


def _flatten(args, base):
    """Merges every leading dimension (vmap's, possibly nested) into one batch dimension."""
    lead = np.broadcast_shapes(*(a.shape[: a.ndim - d] for a, d in zip(args, base)
                                 if a is not None))
    if lead == ():
        return args, None
    out = []
    for a, d in zip(args, base):
        if a is None:
            out.append(None)
        else:
            a = np.broadcast_to(a, lead + a.shape[a.ndim - d:])
            out.append(a.reshape((-1,) + a.shape[len(lead):]))
    return out, lead


def _check(status):
    statuses = [status] if isinstance(status, str) else status
    bad = [(k, s) for k, s in enumerate(statuses) if s not in _USABLE]
    if bad:
        k, s = bad[0]
        raise QpError(f"instance {k} has no solution (status {s}); pass relax=True to solve "
                      "infeasible instances relaxed")


def _options(relax, backend):
    """Hashable options (custom_vjp's non-differentiable argument)."""
    if isinstance(relax, dict):
        relax = tuple(sorted((k, tuple(v) if isinstance(v, (list, tuple)) else v)
                             for k, v in relax.items()))
    return relax, backend


def _relax(relax):
    return dict((k, list(v) if isinstance(v, tuple) else v) for k, v in relax) \
        if isinstance(relax, tuple) else relax


def _sum_to(g, shape):
    """``g`` summed over the dimensions that broadcasting added to an array of ``shape``."""
    extra = g.ndim - len(shape)
    g = g.sum(axis=tuple(range(extra))) if extra else g
    axes = tuple(i for i, (a, b) in enumerate(zip(shape, g.shape)) if a == 1 and b != 1)
    return g.sum(axis=axes, keepdims=True) if axes else g


def _forward(options, *args):
    relax, backend = options
    dtype = args[1].dtype
    flat, lead = _flatten([None if a is None else np.asarray(a, np.float64) for a in args], _BASE)
    u, status = _solve(*flat, relax=_relax(relax), backend=backend)
    _check(status)
    n = flat[1].shape[-1]
    return (u if lead is None else u.reshape(lead + (n,))).astype(dtype)


def _backward(options, g, *args):
    relax, backend = options
    dtypes = [None if a is None else a.dtype for a in args]
    arrays = [None if a is None else np.asarray(a, np.float64) for a in args]
    flat, lead = _flatten(arrays + [np.asarray(g, np.float64)], _BASE + (1,))
    out = _vjp(*flat, relax=_relax(relax), backend=backend)
    keys = ("Q_sym", "q", "G", "h", "lower", "upper", "norm_bound")
    grads = []
    for a, dtype, key in zip(arrays, dtypes, keys):
        if a is None:
            grads.append(None)
            continue
        gr = np.asarray(out[key])
        if lead is not None:
            # One gradient per instance; an argument broadcast over the batch gets their sum.
            gr = _sum_to(gr.reshape(lead + gr.shape[1:]), a.shape)
        grads.append(gr.astype(dtype))
    return tuple(grads)


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def _qp(options, Q, q, G, h, lower, upper, norm_bound):
    args = (Q, q, G, h, lower, upper, norm_bound)
    lead = jnp.broadcast_shapes(*(a.shape[: a.ndim - d] for a, d in zip(args, _BASE)
                                  if a is not None))
    shape = jax.ShapeDtypeStruct(lead + q.shape[-1:], q.dtype)
    return jax.pure_callback(functools.partial(_forward, options), shape, *args,
                             vmap_method="broadcast_all")


def _qp_fwd(options, Q, q, G, h, lower, upper, norm_bound):
    args = (Q, q, G, h, lower, upper, norm_bound)
    return _qp(options, *args), args


def _qp_bwd(options, args, g):
    shapes = tuple(None if a is None else jax.ShapeDtypeStruct(a.shape, a.dtype) for a in args)
    return jax.pure_callback(functools.partial(_backward, options), shapes, g, *args,
                             vmap_method="broadcast_all")


_qp.defvjp(_qp_fwd, _qp_bwd)


def qp(Q, q, G, h, lower=None, upper=None, norm_bound=None, *, relax=None, backend="auto"):
    """``u*`` of ``min 1/2 u^T Q u + q^T u  s.t.  G u <= h, lower <= u <= upper,
    ||u|| <= norm_bound``, differentiable with respect to every array argument. Leading
    dimensions on the arrays (or ``jax.vmap``) make a batch."""
    Q = jnp.asarray(Q)
    Q = 0.5 * (Q + jnp.swapaxes(Q, -1, -2))
    arrays = [None if a is None else jnp.asarray(a) for a in (q, G, h, lower, upper, norm_bound)]
    return _qp(_options(relax, backend), Q, *arrays)
