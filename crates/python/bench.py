"""amcbf.qp against cvxpylayers, in one run, on the same CBF-QP instances.

    python bench.py [--repeats 15]

Times forward+backward (u* and the gradient of w^T u* with respect to q, G and h) of one
instance and of a batch of 64, through the numpy API (one ``vjp`` call, which returns both)
and through the JAX adapter (jitted ``value_and_grad``: its forward solves, its backward
solves again and differentiates), and the same
through cvxpylayers (JAX, its default solver), and prints each one's best round with the ratio. The
instances are the reference vectors' (crates/qp/tests/data/cbf_qp_cvxpylayers.json): Q = 2 I,
one CBF row, a box or a norm bound; the batch perturbs q and h. The single instances' gradients are
compared before anything is timed (ours to 1e-12 between numpy and JAX, to the peer to 1e-3:
its SCS solver is a first-order method); on the batches the script prints how far the peer's
gradients are from ours, and ours from finite differences. cvxpylayers (and cvxpy) are needed by this script only.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

# numpy's OpenBLAS threads spin after a call and take a core from whatever runs next (seen in a
# callgrind profile of this script); none of the timed work needs them.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

import amcbf.qp  # noqa: E402

DATA = Path(__file__).resolve().parent.parent / "qp" / "tests" / "data" / "cbf_qp_cvxpylayers.json"
BATCH = 64


def best_us(fn, repeats, min_time=1.0):
    """The fastest of ``repeats`` rounds' mean time of one call (microseconds), as ``timeit``
    advises: on a shared machine the slower rounds measure the neighbours, and this machine
    kind's rounds of the same call spread by 2-3x. Each round runs ``fn`` enough times to take
    about ``min_time / repeats`` seconds."""
    fn()
    t0 = time.perf_counter()
    fn()
    once = max(time.perf_counter() - t0, 1e-7)
    calls = max(1, int(min_time / repeats / once))
    rounds = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        rounds.append((time.perf_counter() - t0) / calls * 1e6)
    return min(rounds)


def instances():
    insts = json.loads(DATA.read_text())["instances"]
    for inst in insts:
        q = np.asarray(inst["Q"], float)
        assert np.allclose(q, 2 * np.eye(3)), "the cvxpylayers problem is written for Q = 2 I"
    return insts


def batch_of(inst, rng):
    q = np.asarray(inst["q"]) + 0.2 * rng.normal(size=(BATCH, 3))
    h = np.asarray(inst["h"]) + 0.1 * rng.normal(size=(BATCH, 1))
    return q, h


def finite_difference_q(Q, q, G, h, lo, up, r, w, eps=1e-6):
    """d(w^T u*)/dq by central differences of this package's solve."""
    f = lambda q: w @ amcbf.qp.solve(Q, q, G, h, lo, up, r)[0]  # noqa: E731
    return np.array([(f(q + eps * e) - f(q - eps * e)) / (2 * eps) for e in np.eye(len(q))])


def cvxpylayers_layer(inst):
    import cvxpy as cp
    from cvxpylayers.jax import CvxpyLayer

    u = cp.Variable(3)
    q, G, h = cp.Parameter(3), cp.Parameter((1, 3)), cp.Parameter(1)
    cons = [G @ u <= h]
    if inst["lower"] is not None:
        cons += [u >= np.asarray(inst["lower"]), u <= np.asarray(inst["upper"])]
    if inst["norm_bound"] is not None:
        cons += [cp.norm(u, 2) <= inst["norm_bound"]]
    problem = cp.Problem(cp.Minimize(cp.sum_squares(u) + q @ u), cons)
    return CvxpyLayer(problem, parameters=[q, G, h], variables=[u])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15)
    args = ap.parse_args()
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    from amcbf.qp.jax import qp

    rng = np.random.default_rng(0)
    cases = []
    for inst in instances():
        Q, G = np.asarray(inst["Q"], float), np.asarray(inst["G"], float)
        q, h = np.asarray(inst["q"], float), np.asarray(inst["h"], float)
        lo, up, r = (None if inst[k] is None else np.asarray(inst[k], float)
                     for k in ("lower", "upper", "norm_bound"))
        w = np.asarray(inst["grad_u"], float)
        qb, hb = batch_of(inst, rng)
        cases.append((inst, Q, G, q, h, lo, up, r, w, qb, hb, np.tile(w, (BATCH, 1))))

    # This package through numpy first, before JAX has started the thread pool of its CPU
    # client. One vjp call solves and differentiates (it returns u* with the gradients).
    numpy_us = {}
    for inst, Q, G, q, h, lo, up, r, w, qb, hb, wb in cases:
        numpy_us[inst["name"]] = (
            best_us(lambda: amcbf.qp.vjp(Q, q, G, h, lo, up, r, w), args.repeats),
            best_us(lambda: amcbf.qp.vjp(Q, qb, G, hb, lo, up, r, wb), args.repeats) / BATCH,
        )

    rows, agreement = [], []
    for inst, Q, G, q, h, lo, up, r, w, qb, hb, wb in cases:
        def ours_numpy():
            return amcbf.qp.vjp(Q, q, G, h, lo, up, r, w)

        def ours_numpy_batch():
            return amcbf.qp.vjp(Q, qb, G, hb, lo, up, r, wb)

        jl, ju = (None, None) if lo is None else (jnp.asarray(lo), jnp.asarray(up))
        ours_jax = jax.jit(jax.value_and_grad(
            lambda q, G, h: qp(Q, q, G, h, jl, ju, r) @ w, argnums=(0, 1, 2)))
        ours_jax_batch = jax.jit(jax.value_and_grad(
            lambda q, G, h: jnp.sum(jax.vmap(lambda q, h: qp(Q, q, G, h, jl, ju, r))(q, h) * wb),
            argnums=(0, 1, 2)))

        layer = cvxpylayers_layer(inst)
        peer = jax.value_and_grad(lambda q, G, h: layer(q, G, h)[0] @ w, argnums=(0, 1, 2))
        peer_batch = jax.value_and_grad(
            lambda q, G, h: jnp.sum(layer(q, G, h)[0] * wb), argnums=(0, 1, 2))
        Gb = np.tile(G, (BATCH, 1, 1))

        # The same numbers first: u and the gradients, ours against the peer's.
        ref = ours_numpy()
        _, (pq, pG, ph) = peer(q, G, h)
        _, (jq, jG, jh) = ours_jax(q, G, h)
        for name, a, b, c in [("q", ref["q"], pq, jq), ("G", ref["G"], pG, jG),
                              ("h", ref["h"], ph, jh)]:
            assert np.allclose(a, b, atol=1e-3), (inst["name"], name, a, b)
            assert np.allclose(a, c, atol=1e-12), (inst["name"], name, a, c)
        # In the batch the peer's gradient can be far off where two constraints are active
        # (its SCS point is inexact); ours is checked against finite differences there.
        _, (bq, _, _) = peer_batch(qb, Gb, hb)
        oq = ours_numpy_batch()["q"]
        gap = np.abs(oq - bq).max(axis=1)
        fd_gap = max(np.abs(oq[k] - finite_difference_q(Q, qb[k], G, hb[k], lo, up, r, w)).max()
                     for k in range(BATCH))
        agreement.append((inst["name"], gap.max(), int((gap > 1e-3).sum()), fd_gap))

        block = lambda out: jax.block_until_ready(out)  # noqa: E731
        t = {
            "amcbf.qp numpy, one": numpy_us[inst["name"]][0],
            "amcbf.qp jax, one": best_us(lambda: block(ours_jax(q, G, h)), args.repeats),
            "cvxpylayers, one": best_us(lambda: block(peer(q, G, h)), args.repeats, 2.0),
            "amcbf.qp numpy, batch": numpy_us[inst["name"]][1],
            "amcbf.qp jax, batch": best_us(lambda: block(ours_jax_batch(qb, G, hb)),
                                             args.repeats) / BATCH,
            "cvxpylayers, batch": best_us(lambda: block(peer_batch(qb, Gb, hb)), args.repeats,
                                            4.0) / BATCH,
        }
        rows.append((inst["name"], t))

    print(f"forward+backward, microseconds (per instance for the batch of {BATCH}); best of "
          f"{args.repeats} rounds")
    print(f"{'instance':<14}{'path':<8}{'numpy':>10}{'jax':>10}{'cvxpylayers':>13}"
          f"{'ratio numpy':>13}{'ratio jax':>11}")
    for name, t in rows:
        for path in ("one", "batch"):
            n, j, p = (t[f"amcbf.qp numpy, {path}"], t[f"amcbf.qp jax, {path}"],
                       t[f"cvxpylayers, {path}"])
            print(f"{name:<14}{path:<8}{n:>10.2f}{j:>10.2f}{p:>13.0f}{p / n:>12.0f}x{p / j:>10.0f}x")
    print(f"\nagreement on the batches of {BATCH}, dL/dq: largest |amcbf.qp - cvxpylayers|, "
          "instances apart by more than 1e-3, largest |amcbf.qp - finite differences|")
    for name, gap, apart, fd_gap in agreement:
        print(f"{name:<14}{gap:>12.2e}{apart:>6d}{fd_gap:>12.2e}")


if __name__ == "__main__":
    main()
