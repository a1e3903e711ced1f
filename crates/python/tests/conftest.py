"""Shared instances for the tests: random feasible QPs of the layer's three kinds."""

import numpy as np
import pytest


def random_instance(rng, n=3, m=2, kind="box"):
    """A random strictly convex QP with ``m`` rows of ``G`` that a point inside the box (or ball)
    satisfies strictly, so that it is feasible: ``kind`` is ``box``, ``norm`` or ``plain``."""
    a = rng.normal(size=(n, n))
    Q = a @ a.T + n * np.eye(n)
    q = rng.normal(size=n) * 2.0
    G = rng.normal(size=(m, n))
    inside = rng.uniform(-0.3, 0.3, size=n)
    h = G @ inside + rng.uniform(0.05, 0.6, size=m)
    parts = dict(Q=Q, q=q, G=G, h=h, lower=None, upper=None, norm_bound=None)
    if kind == "box":
        parts["lower"], parts["upper"] = -np.ones(n), np.ones(n) * 0.8
    elif kind == "norm":
        parts["norm_bound"] = 0.9
    return parts


def margins(parts, u):
    """Distances of ``u`` from every inequality's boundary (rows of G, box sides, norm ball)."""
    d = list(parts["h"] - parts["G"] @ u)
    if parts["lower"] is not None:
        d += list(u - parts["lower"]) + list(parts["upper"] - u)
    if parts["norm_bound"] is not None:
        d.append(parts["norm_bound"] - np.linalg.norm(u))
    return np.abs(np.array(d))


def well_posed(parts, u):
    """No inequality is nearly but not exactly active: a finite difference then stays on one
    active set."""
    d = margins(parts, u)
    return not np.any((d > 1e-7) & (d < 1e-3))


def well_posed_instances(rng, kind, tries):
    """Of ``tries`` random instances of ``kind``, those on which a finite difference stays on one
    active set (``well_posed`` at their solution)."""
    import amcbf.qp

    for _ in range(tries):
        parts = random_instance(rng, kind=kind)
        u, _ = amcbf.qp.solve(*(parts[k] for k in ("Q", "q", "G", "h", "lower", "upper",
                                                   "norm_bound")))
        if well_posed(parts, u):
            yield parts


@pytest.fixture
def rng():
    return np.random.default_rng(7)
