"""Bad input is refused with a message that names the argument; infeasible instances are a
status (or relaxed, or an exception in the adapters), never a crash."""

import numpy as np
import pytest

import amcbf.qp

Q, q, G, h = 2 * np.eye(2), np.array([-1.0, 0.0]), np.array([[1.0, 0.0]]), np.array([0.0])


@pytest.mark.parametrize("args, error, words", [
    ((np.eye(3), q, G, h), ValueError, "Q has shape (3, 3), expected (2, 2)"),
    ((Q, q, np.ones((1, 3)), h), ValueError, "G has shape (1, 3), expected (1, 2)"),
    ((Q, q, G, np.zeros(2)), ValueError, "h has shape (2,), expected (1,)"),
    ((Q, np.zeros((2, 2, 2)), G, h), ValueError, "q must have shape (n,) or (batch, n)"),
    ((Q, np.zeros(0), G, h), ValueError, "q must have shape"),
    ((Q, q, G, None), ValueError, "G and h come together"),
    ((Q, [[1.0, 0.0]] * 3, np.ones((2, 1, 2)), h), ValueError, "batch sizes differ: q has 3, G has 2"),
    ((Q, [np.nan, 0.0], G, h), ValueError, "q holds a non-finite value NaN at [0]"),
    ((Q, q, [[np.inf, 0.0]], h), ValueError, "G holds a non-finite value inf at [0][0]"),
    ((np.array([[1.0, 2.0], [2.0, 1.0]]), q, G, h), ValueError, "Q is not positive definite"),
    ((np.array([[2.0, 1.0], [0.0, 2.0]]), q, G, h), ValueError, "Q is not symmetric"),
    ((Q, np.array([1 + 1j, 0]), G, h), TypeError, "q must hold real numbers"),
    ((Q, ["a", "b"], G, h), TypeError, "q must hold real numbers"),
    ((Q, [[1.0, 0.0], [1.0]], G, h), ValueError, "q is not an array"),
])
def test_bad_data_names_the_argument(args, error, words):
    with pytest.raises(error) as e:
        amcbf.qp.solve(*args)
    assert words in str(e.value)


def test_bad_options_and_bounds_are_refused():
    with pytest.raises(ValueError, match="lower\\[0\\] = 1 exceeds upper\\[0\\] = 0"):
        amcbf.qp.solve(Q, q, G, h, [1.0, 0.0], [0.0, 1.0])
    with pytest.raises(ValueError, match="a box needs both lower and upper"):
        amcbf.qp.solve(Q, q, G, h, lower=[-1.0, -1.0])
    with pytest.raises(ValueError, match="norm_bound must be positive"):
        amcbf.qp.solve(Q, q, G, h, norm_bound=-1.0)
    with pytest.raises(ValueError, match="norm_bound has shape \\(2, 2\\), expected \\(\\) or \\(batch,\\)"):
        amcbf.qp.solve(Q, q, G, h, norm_bound=np.ones((2, 2)))
    with pytest.raises(ValueError, match="backend must be 'auto', 'clarabel' or 'fast'"):
        amcbf.qp.solve(Q, q, G, h, backend="osqp")
    with pytest.raises(ValueError, match="threads must be at least 1"):
        amcbf.qp.solve(Q, q, G, h, threads=0)
    with pytest.raises(ValueError, match="unknown key"):
        amcbf.qp.solve(Q, q, G, h, relax={"weight": 1.0})
    with pytest.raises(ValueError, match="quadratic_penalty must be positive"):
        amcbf.qp.solve(Q, q, G, h, relax={"quadratic_penalty": 0.0})
    with pytest.raises(ValueError, match="row 3 does not exist"):
        amcbf.qp.solve(Q, q, G, h, relax={"rows": [3]})
    with pytest.raises(ValueError, match="grad_u holds a non-finite value"):
        amcbf.qp.vjp(Q, q, G, h, None, None, None, [np.nan, 1.0])
    with pytest.raises(ValueError, match="grad_u has shape \\(3,\\)"):
        amcbf.qp.vjp(Q, q, G, h, None, None, None, [1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="instance 1: Q is not positive definite"):
        amcbf.qp.solve(np.stack([Q, -Q]), q, G, h)


# u_0 >= 2 inside the box [-1, 1]^2.
INFEASIBLE = (2 * np.eye(2), np.zeros(2), np.array([[-1.0, 0.0]]), np.array([-2.0]),
              -np.ones(2), np.ones(2))


def test_an_infeasible_instance_is_a_status_or_relaxed():
    u, status = amcbf.qp.solve(*INFEASIBLE)
    assert status == "infeasible" and np.all(np.isnan(u))
    out = amcbf.qp.vjp(*INFEASIBLE, None, [1.0, 1.0])
    assert out["status"] == "infeasible"
    assert all(np.all(out[k] == 0) for k in ("q", "G", "h", "Q", "lower", "upper"))
    u, status = amcbf.qp.solve(*INFEASIBLE, relax=True)
    assert status == "relaxed"
    np.testing.assert_allclose(u, [1.0, 0.0], atol=1e-9)  # the box stays hard
    # In a batch, only the infeasible instance is flagged.
    upper = np.stack([np.ones(2), 3 * np.ones(2)])
    u, status = amcbf.qp.solve(*INFEASIBLE[:5], upper)
    assert status == ["infeasible", "solved"]
    assert np.all(np.isnan(u[0])) and np.all(np.isfinite(u[1]))


def test_the_jax_adapter_raises_on_an_infeasible_instance():
    jnp = pytest.importorskip("jax.numpy")
    from amcbf.qp.jax import qp
    with pytest.raises(Exception, match="instance 0 has no solution \\(status infeasible\\)"):
        qp(*map(jnp.asarray, INFEASIBLE)).block_until_ready()
    u = qp(*map(jnp.asarray, INFEASIBLE), relax=True)
    assert abs(float(u[0]) - 1.0) < 1e-6
