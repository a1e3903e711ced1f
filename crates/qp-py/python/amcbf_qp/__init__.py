"""A differentiable convex QP layer (the CBF safety filter of AM-CBF), compiled from Rust.

One instance, in the layer's standard form::

    minimize    1/2 u^T Q u + q^T u
    subject to  G u <= h,   lower <= u <= upper (optional),   ||u||_2 <= norm_bound (optional)

``solve`` returns ``(u, status)``; ``vjp`` returns the gradient of ``grad_u^T u*`` with respect
to every parameter, as a dict with the keys of the Rust crate's ``qp_json`` example. A leading
batch dimension on any argument makes a batch; arguments without it are shared by every
instance. ``amcbf_qp.jax`` and ``amcbf_qp.torch`` wrap the same two calls as differentiable
functions.
"""

from __future__ import annotations

import os

import numpy as np

from . import _core
from ._core import QpError

__all__ = ["solve", "vjp", "QpError", "STATUSES"]

#: Every status ``solve`` can report. ``relaxed`` is a point of the relaxed problem (slack on
#: rows of ``G``), given only when a relaxation was asked for and the hard problem is infeasible.
STATUSES = ("solved", "inaccurate", "relaxed", "infeasible", "max_iterations", "numerical_error")

# (name, number of dimensions of one instance's part)
_PARTS = (("Q", 2), ("q", 1), ("G", 2), ("h", 1), ("lower", 1), ("upper", 1), ("norm_bound", 0))


def _array(name, value):
    """``value`` as a float64 array, refused with a message naming ``name`` if it is not real."""
    try:
        a = np.asarray(value)
    except Exception as e:  # ragged lists and the like
        raise ValueError(f"{name} is not an array: {e}") from None
    if a.dtype.kind not in "fiu":
        raise TypeError(f"{name} must hold real numbers, got dtype {a.dtype}")
    return np.asarray(a, dtype=np.float64, order="C")


class _Batch:
    """The arguments checked and broadcast to one batch of ``b`` instances (``n`` variables,
    ``m`` rows of ``G``); ``batched`` tells whether the caller gave a batch dimension."""

    def __init__(self, Q, q, G, h, lower, upper, norm_bound, grad_u=None):
        given = {"Q": Q, "q": q, "G": G, "h": h, "lower": lower, "upper": upper,
                 "norm_bound": norm_bound}
        parts = {name: None if given[name] is None else _array(name, given[name])
                 for name, _ in _PARTS}
        if parts["Q"] is None or parts["q"] is None:
            raise ValueError("Q and q are required")
        q_arr = parts["q"]
        if q_arr.ndim not in (1, 2) or q_arr.shape[-1] == 0:
            raise ValueError(f"q must have shape (n,) or (batch, n) with n >= 1, got {q_arr.shape}")
        n = q_arr.shape[-1]
        if (parts["G"] is None) != (parts["h"] is None):
            raise ValueError("G and h come together: give both or neither")
        if parts["G"] is None:
            parts["G"], parts["h"] = np.zeros((0, n)), np.zeros(0)
        g_arr = parts["G"]
        if g_arr.ndim not in (2, 3):
            raise ValueError(f"G must have shape (m, n) or (batch, m, n), got {g_arr.shape}")
        m = g_arr.shape[-2]
        if grad_u is not None:
            parts["grad_u"] = _array("grad_u", grad_u)
        expected = {"Q": (n, n), "q": (n,), "G": (m, n), "h": (m,), "lower": (n,),
                    "upper": (n,), "norm_bound": (), "grad_u": (n,)}
        sizes = {}
        for name, a in parts.items():
            if a is None:
                continue
            want = expected[name]
            if a.shape == want:
                continue
            if a.ndim == len(want) + 1 and a.shape[1:] == want:
                sizes[name] = a.shape[0]
                continue
            raise ValueError(
                f"{name} has shape {a.shape}, expected {want} or (batch, {', '.join(map(str, want))})"
                .replace(", )", ")")
                + f" (n = {n} from q, m = {m} from G)"
            )
        if len(set(sizes.values())) > 1:
            raise ValueError("batch sizes differ: "
                             + ", ".join(f"{k} has {v}" for k, v in sizes.items()))
        self.batched = bool(sizes)
        self.b = next(iter(sizes.values())) if sizes else 1
        self.n, self.m = n, m
        self.shared = {name for name, a in parts.items() if a is not None and name not in sizes}
        if "grad_u" in parts:
            bad = np.flatnonzero(~np.isfinite(parts["grad_u"]))
            if bad.size:
                raise ValueError(f"grad_u holds a non-finite value at flat index {bad[0]}")
        self.flat = {}
        for name, a in parts.items():
            if a is not None:
                full = np.broadcast_to(a, (self.b,) + expected[name])
                self.flat[name] = np.ascontiguousarray(full).reshape(-1)
            else:
                self.flat[name] = None

    def args(self):
        f = self.flat
        return ((self.b, self.n, self.m), f["Q"], f["q"], f["G"], f["h"], f["lower"],
                f["upper"], f["norm_bound"])

    def shape(self, flat, part_shape):
        """A flat result as one array per instance (batched) or one array."""
        a = flat.reshape((self.b,) + part_shape)
        return a if self.batched else a[0]


def _relax(relax):
    """The relaxation as the core takes it: ``None`` or (linear, quadratic, rows)."""
    if relax is None or relax is False:
        return None
    if relax is True:
        relax = {}
    if not isinstance(relax, dict):
        raise TypeError(f"relax must be None, True or a dict, got {type(relax).__name__}")
    unknown = set(relax) - {"linear_penalty", "quadratic_penalty", "rows"}
    if unknown:
        raise ValueError(f"relax: unknown key(s) {sorted(unknown)}; "
                         "known: linear_penalty, quadratic_penalty, rows")
    rows = relax.get("rows")
    return (float(relax.get("linear_penalty", 1e3)), float(relax.get("quadratic_penalty", 2.0)),
            None if rows is None else [int(r) for r in rows])


def _threads(threads):
    return (os.cpu_count() or 1) if threads is None else int(threads)


def solve(Q, q, G, h, lower=None, upper=None, norm_bound=None, *, relax=None, backend="auto",
          threads=None):
    """Solves one QP, or a batch when any argument has a leading batch dimension.

    Returns ``(u, status)``: ``u`` of shape ``(n,)`` (or ``(batch, n)``), ``NaN`` for an instance
    without a solution, and the status word (or a list of them, one per instance), one of
    ``STATUSES``. ``relax`` (``True`` or a dict with ``linear_penalty``, ``quadratic_penalty``,
    ``rows``) solves an infeasible instance with penalised slack on rows of ``G`` (the box and the
    norm bound stay hard); its status is then ``relaxed``. ``backend`` is ``auto`` (an exact
    active-set path for small instances with ``Q = c I``, Clarabel otherwise), ``clarabel`` or
    ``fast``; a batch runs on ``threads`` threads (all cores by default) with the GIL released.
    Invalid data (shapes, non-finite values, a ``Q`` that is not symmetric positive definite)
    raises ``ValueError`` or ``TypeError`` naming the argument.
    """
    batch = _Batch(Q, q, G, h, lower, upper, norm_bound)
    u, status, _ = _core.solve(*batch.args(), _relax(relax), backend, _threads(threads))
    return batch.shape(u, (batch.n,)), status if batch.batched else status[0]


def vjp(Q, q, G, h, lower, upper, norm_bound, grad_u, *, relax=None, backend="auto",
        threads=None):
    """The gradient of ``grad_u^T u*`` with respect to every parameter of the QP.

    Returns a dict with the keys ``Q`` (every entry independent: ``d_u u^T``), ``Q_sym`` (for a
    symmetric parametrisation), ``q``, ``G``, ``h``, ``lower``, ``upper`` and ``norm_bound``
    (``None`` where the problem has no such part), plus ``u`` and ``status`` as ``solve`` gives
    them. In a batch every gradient has the leading batch dimension, one per instance, shared
    arguments included (sum over it for a shared argument's total). An instance without a
    solution has a zero gradient; check ``status``.
    """
    batch = _Batch(Q, q, G, h, lower, upper, norm_bound, grad_u)
    u, status, flat = _core.vjp(*batch.args(), batch.flat["grad_u"], _relax(relax), backend,
                                _threads(threads))
    n, m = batch.n, batch.m
    shapes = {"Q": (n, n), "Q_sym": (n, n), "q": (n,), "G": (m, n), "h": (m,), "lower": (n,),
              "upper": (n,), "norm_bound": ()}
    out = {k: None if flat[k] is None else batch.shape(flat[k], s) for k, s in shapes.items()}
    out["u"] = batch.shape(u, (n,))
    out["status"] = status if batch.batched else status[0]
    return out
