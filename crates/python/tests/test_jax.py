"""The JAX adapter: gradients against finite differences (jax.test_util.check_grads), vmap and
jit against the numpy batch, shared arguments, float32."""

import numpy as np
import pytest

jax = pytest.importorskip("jax")
import jax.numpy as jnp  # noqa: E402
from jax.test_util import check_grads  # noqa: E402

import amcbf.qp  # noqa: E402
from amcbf.qp.jax import qp  # noqa: E402
from conftest import random_instance, well_posed_instances  # noqa: E402

jax.config.update("jax_enable_x64", True)
PARTS = ("Q", "q", "G", "h", "lower", "upper", "norm_bound")


@pytest.mark.parametrize("kind", ["box", "norm", "plain"])
def test_gradients_match_finite_differences(rng, kind):
    checked = 0
    for parts in well_posed_instances(rng, kind, 10):
        names = [k for k in PARTS if parts[k] is not None]
        w = jnp.asarray(rng.normal(size=3))

        def f(*xs):
            kw = dict(zip(names, xs))
            return qp(**kw) @ w

        check_grads(f, tuple(jnp.asarray(parts[k]) for k in names), order=1, modes=["rev"],
                    eps=1e-6, atol=1e-6, rtol=1e-6)
        checked += 1
    assert checked >= 5


def test_vmap_and_jit_are_the_numpy_batch(rng):
    b = 16
    insts = [random_instance(rng, kind="box") for _ in range(b)]
    q = np.stack([p["q"] for p in insts])
    G = np.stack([p["G"] for p in insts])
    h = np.stack([p["h"] for p in insts])
    Q, lower, upper = insts[0]["Q"], insts[0]["lower"], insts[0]["upper"]
    w = rng.normal(size=(b, 3))
    want = amcbf.qp.vjp(Q, q, G, h, lower, upper, None, w)

    def loss(q, G, h, Q):
        u = jax.vmap(lambda q, G, h: qp(Q, q, G, h, lower, upper))(q, G, h)
        return jnp.sum(u * w), u

    (value, u), grads = jax.jit(jax.value_and_grad(loss, argnums=(0, 1, 2, 3), has_aux=True))(
        q, G, h, Q)
    np.testing.assert_allclose(u, want["u"], atol=1e-12)
    np.testing.assert_allclose(grads[0], want["q"], atol=1e-12)
    np.testing.assert_allclose(grads[1], want["G"], atol=1e-12)
    np.testing.assert_allclose(grads[2], want["h"], atol=1e-12)
    # Q is shared by the batch: its gradient is the sum of the instances' (symmetric) ones.
    np.testing.assert_allclose(grads[3], want["Q_sym"].sum(axis=0), atol=1e-12)
    # Without vmap, leading dimensions on the arrays are the same batch.
    direct = jax.grad(lambda q: jnp.sum(qp(Q, q, G, h, lower, upper) * w))(q)
    np.testing.assert_allclose(direct, want["q"], atol=1e-12)


def test_float32_inputs_give_float32_results():
    Q = jnp.eye(2, dtype=jnp.float32) * 2
    q = jnp.array([-1.0, -0.5], dtype=jnp.float32)
    G = jnp.array([[1.0, 0.0]], dtype=jnp.float32)
    h = jnp.zeros(1, dtype=jnp.float32)
    u = qp(Q, q, G, h)
    assert u.dtype == jnp.float32
    g = jax.grad(lambda q: qp(Q, q, G, h).sum())(q)
    assert g.dtype == jnp.float32
    np.testing.assert_allclose(g, [0.0, -0.5], atol=1e-6)
