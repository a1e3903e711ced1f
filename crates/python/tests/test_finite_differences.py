"""vjp against central finite differences of grad_u^T u*, on random instances, single and in
batches (shared and per-instance arguments)."""

import numpy as np
import pytest

import amcbf.qp
from conftest import random_instance, well_posed

EPS = 1e-6
PARTS = ("Q", "q", "G", "h", "lower", "upper", "norm_bound")


def loss(parts, w):
    u, status = amcbf.qp.solve(*(parts[k] for k in PARTS))
    assert status == "solved"
    return float(w @ u)


def numeric(parts, w, key):
    """d(w^T u*)/d(part) by central differences; ``Q`` perturbed symmetrically (both entries),
    against which ``Q_sym`` is the gradient of a symmetric parametrisation."""
    base = np.asarray(parts[key], dtype=float)
    grad = np.zeros_like(base)
    for idx in np.ndindex(base.shape):
        def at(step):
            p = dict(parts)
            x = base.copy()
            x[idx] += step
            if key == "Q" and idx[0] != idx[1]:
                x[idx[::-1]] += step
            p[key] = x if x.ndim else float(x)
            return loss(p, w)
        d = (at(EPS) - at(-EPS)) / (2 * EPS)
        grad[idx] = d / 2 if key == "Q" and idx[0] != idx[1] else d
    return grad


@pytest.mark.parametrize("kind", ["box", "norm", "plain"])
def test_every_gradient_matches_finite_differences(rng, kind):
    checked, active = 0, 0
    for _ in range(40):
        parts = random_instance(rng, kind=kind)
        w = rng.normal(size=3)
        u, _ = amcbf.qp.solve(*(parts[k] for k in PARTS))
        if not well_posed(parts, u):
            continue
        out = amcbf.qp.vjp(*(parts[k] for k in PARTS), w)
        np.testing.assert_array_equal(out["u"], u)
        active += int(np.any(np.abs(out["h"]) > 1e-6))
        for key, grad_key in [("q", "q"), ("G", "G"), ("h", "h"), ("Q", "Q_sym"),
                              ("lower", "lower"), ("upper", "upper"),
                              ("norm_bound", "norm_bound")]:
            if parts[key] is None:
                assert out[grad_key] is None
                continue
            np.testing.assert_allclose(out[grad_key], numeric(parts, w, key), atol=1e-6,
                                       rtol=0, err_msg=f"{kind}: d/d{key}")
        checked += 1
    # The check covered instances, and some with an active row of G.
    assert checked >= 20 and active >= 5, (checked, active)


def test_a_batch_is_its_instances_one_by_one(rng):
    b = 64
    insts = [random_instance(rng, kind="box") for _ in range(b)]
    stack = {k: np.stack([p[k] for p in insts]) for k in ("Q", "q", "G", "h")}
    lower, upper = insts[0]["lower"], insts[0]["upper"]  # shared by the batch
    w = rng.normal(size=(b, 3))
    out = amcbf.qp.vjp(stack["Q"], stack["q"], stack["G"], stack["h"], lower, upper, None, w)
    assert out["u"].shape == (b, 3) and out["G"].shape == (b, 2, 3)
    assert out["lower"].shape == (b, 3), "shared arguments get one gradient per instance"
    for k, p in enumerate(insts):
        one = amcbf.qp.vjp(*(p[key] for key in PARTS), w[k])
        for key in ("u", "q", "G", "h", "Q", "Q_sym", "lower", "upper"):
            np.testing.assert_array_equal(out[key][k], one[key], err_msg=f"{key}[{k}]")
        assert out["status"][k] == one["status"]


def test_batch_gradients_match_finite_differences(rng):
    b = 6
    insts = [random_instance(rng, kind="norm") for _ in range(b)]
    Q = insts[0]["Q"]  # shared
    q = np.stack([p["q"] for p in insts])
    G = np.stack([p["G"] for p in insts])
    h = np.stack([p["h"] for p in insts])
    w = rng.normal(size=(b, 3))
    out = amcbf.qp.vjp(Q, q, G, h, None, None, 0.9, w)

    def total(q, h):
        u, status = amcbf.qp.solve(Q, q, G, h, norm_bound=0.9)
        assert status == ["solved"] * b
        return float(np.sum(w * u))

    for k in range(b):
        for j in range(2):
            dh = np.zeros_like(h)
            dh[k, j] = EPS
            fd = (total(q, h + dh) - total(q, h - dh)) / (2 * EPS)
            assert abs(out["h"][k, j] - fd) < 1e-6, (k, j, out["h"][k, j], fd)
        for j in range(3):
            dq = np.zeros_like(q)
            dq[k, j] = EPS
            fd = (total(q + dq, h) - total(q - dq, h)) / (2 * EPS)
            assert abs(out["q"][k, j] - fd) < 1e-6, (k, j, out["q"][k, j], fd)


def test_threads_do_not_change_the_bits(rng):
    b = 400
    insts = [random_instance(rng, kind="box") for _ in range(b)]
    stack = [np.stack([p[k] for p in insts]) for k in ("Q", "q", "G", "h", "lower", "upper")]
    w = rng.normal(size=(b, 3))
    one = amcbf.qp.vjp(*stack, None, w, threads=1)
    two = amcbf.qp.vjp(*stack, None, w, threads=2)
    for key in ("u", "q", "G", "h", "Q", "lower", "upper"):
        np.testing.assert_array_equal(one[key], two[key], err_msg=key)


def test_a_call_after_calls_of_other_shapes_and_a_refused_batch_gives_the_same_bits(rng):
    """A call refills the problems and solutions of the last one: results must not depend on
    what came before (other sizes, a box or a norm bound or neither, a batch refused half way)."""
    first = [random_instance(rng, kind="box") for _ in range(8)]
    stack = {k: None if first[0][k] is None else np.stack([p[k] for p in first]) for k in PARTS}
    w = rng.normal(size=(8, 3))

    def batch_call():
        return amcbf.qp.vjp(*(stack[k] for k in PARTS), grad_u=w)

    before = batch_call()
    for kind, n, m in [("norm", 2, 1), ("plain", 5, 4), ("box", 3, 2)]:
        p = random_instance(rng, n=n, m=m, kind=kind)
        amcbf.qp.vjp(*(p[k] for k in PARTS), grad_u=np.ones(n))
    refused = dict(stack, q=stack["q"].copy())
    refused["q"][5, 1] = np.nan
    with pytest.raises(ValueError, match="instance 5"):
        amcbf.qp.vjp(*(refused[k] for k in PARTS), grad_u=w)
    after = batch_call()
    for key, value in before.items():
        if isinstance(value, np.ndarray):
            assert np.array_equal(value, after[key]), key
        else:
            assert value == after[key], key
