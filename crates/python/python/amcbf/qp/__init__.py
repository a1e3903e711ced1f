"""A differentiable convex QP layer (the CBF safety filter of AM-CBF), compiled from Rust.

One instance, in the layer's standard form::

    minimize    1/2 u^T Q u + q^T u
    subject to  G u <= h,   lower <= u <= upper (optional),   ||u||_2 <= norm_bound (optional)

``solve`` returns ``(u, status)``; ``vjp`` returns the gradient of ``grad_u^T u*`` with respect
to every parameter, as a dict with the keys of the Rust crate's ``qp_json`` example. A leading
batch dimension on any argument makes a batch; arguments without it are shared by every
instance. ``amcbf.qp.jax`` and ``amcbf.qp.torch`` wrap the same two calls as differentiable
functions.
"""

from __future__ import annotations

import os

import numpy as np

from .. import _core
from .._core import QpError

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


def _arrays(Q, q, G, h, lower, upper, norm_bound):
    """The arguments as float64 arrays (``None`` kept), each refused by name if it is not real;
    arrays that already are float64 pass through untouched."""
    if (G is None) != (h is None):
        raise ValueError("G and h come together: give both or neither")
    return tuple(a if a is None or (type(a) is np.ndarray and a.dtype == np.float64)
                 else _array(name, a)
                 for (name, _), a in zip(_PARTS, (Q, q, G, h, lower, upper, norm_bound)))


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


_ALL_CORES = os.cpu_count() or 1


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
    return _core.solve(_arrays(Q, q, G, h, lower, upper, norm_bound), _relax(relax), backend,
                       _ALL_CORES if threads is None else threads)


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
    if not (type(grad_u) is np.ndarray and grad_u.dtype == np.float64):
        grad_u = _array("grad_u", grad_u)
    return _core.vjp(_arrays(Q, q, G, h, lower, upper, norm_bound), grad_u, _relax(relax),
                     backend, _ALL_CORES if threads is None else threads)
