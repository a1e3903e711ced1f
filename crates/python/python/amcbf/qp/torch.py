"""``amcbf.qp`` as a differentiable PyTorch function (``torch.autograd.Function``).

``qp(Q, q, G, h, lower=None, upper=None, norm_bound=None)`` returns ``u*`` as a tensor whose
backward gives the gradient of every tensor argument. The objective depends on ``Q``'s
symmetric part only, so ``Q`` is symmetrised first and its gradient is that of every entry.
Leading dimensions make a batch (an argument without them is shared, and gets the sum of the
instances' gradients). Computed in float64 on the CPU; the result has ``q``'s dtype and device.
An instance without a solution raises ``amcbf.qp.QpError``, unless ``relax`` asks for the relaxed
problem.
"""

from __future__ import annotations

import numpy as np
import torch

from . import QpError, vjp as _vjp, solve as _solve

__all__ = ["qp"]

_USABLE = ("solved", "inaccurate", "relaxed")


def _numpy(t):
    if t is None:
        return None
    if isinstance(t, torch.Tensor):
        return t.detach().cpu().to(torch.float64).numpy()
    return np.asarray(t, dtype=np.float64)


def _check(status):
    statuses = [status] if isinstance(status, str) else status
    for k, s in enumerate(statuses):
        if s not in _USABLE:
            raise QpError(f"instance {k} has no solution (status {s}); pass relax=True to solve "
                          "infeasible instances relaxed")


def _sum_to(g, shape):
    """``g`` summed over the dimensions that broadcasting added to a tensor of ``shape``."""
    extra = g.ndim - len(shape)
    g = g.sum(axis=tuple(range(extra))) if extra else g
    axes = tuple(i for i, (a, b) in enumerate(zip(shape, g.shape)) if a == 1 and b != 1)
    return g.sum(axis=axes, keepdims=True) if axes else g


class _Qp(torch.autograd.Function):
    @staticmethod
    def forward(ctx, relax, backend, Q, q, G, h, lower, upper, norm_bound):
        args = (Q, q, G, h, lower, upper, norm_bound)
        arrays = [_numpy(a) for a in args]
        u, status = _solve(*arrays, relax=relax, backend=backend)
        _check(status)
        ctx.options = (relax, backend)
        ctx.arrays = arrays
        return torch.as_tensor(u, dtype=q.dtype, device=q.device)

    @staticmethod
    def backward(ctx, grad_u):
        relax, backend = ctx.options
        arrays = ctx.arrays
        out = _vjp(*arrays, _numpy(grad_u), relax=relax, backend=backend)
        batched = not isinstance(out["status"], str)
        grads = []
        keys = ("Q_sym", "q", "G", "h", "lower", "upper", "norm_bound")
        for a, key, needed in zip(arrays, keys, ctx.needs_input_grad[2:]):
            if a is None or not needed:
                grads.append(None)
                continue
            g = np.asarray(out[key])
            g = _sum_to(g, a.shape) if batched else g
            grads.append(torch.as_tensor(g, dtype=grad_u.dtype, device=grad_u.device))
        return (None, None, *grads)


def qp(Q, q, G, h, lower=None, upper=None, norm_bound=None, *, relax=None, backend="auto"):
    """``u*`` of ``min 1/2 u^T Q u + q^T u  s.t.  G u <= h, lower <= u <= upper,
    ||u|| <= norm_bound``, differentiable with respect to every tensor argument."""
    Q = 0.5 * (Q + Q.transpose(-1, -2))
    return _Qp.apply(relax, backend, Q, q, G, h, lower, upper, norm_bound)
