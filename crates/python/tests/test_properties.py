"""Property tests (Hypothesis) of the package's entry points: for any arguments, of any shape,
dtype or value (NaN, infinities, huge numbers, empty and ragged arrays, strings), ``solve`` and
``vjp`` either answer or raise ``ValueError`` / ``TypeError`` with a message; never another
exception, never a crash. On valid random problems the answer is feasible and its status one of
``STATUSES``."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st
from hypothesis.extra import numpy as hnp

import amcbf.qp

SETTINGS = settings(max_examples=300, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow])

# Values that reach every check: ordinary numbers, zeros, NaN, infinities, the extremes.
floats = st.one_of(st.floats(-4.0, 4.0), st.sampled_from([0.0, np.nan, np.inf, -np.inf,
                                                           1e308, -1e308, 5e-324]))
dtypes = st.sampled_from([np.float64, np.float32, np.int64, np.bool_, np.complex128])


@st.composite
def any_array(draw):
    """An array of 0 to 3 dimensions of up to 3 entries each, of one of several dtypes."""
    shape = draw(hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=3))
    dtype = draw(dtypes)
    values = draw(hnp.arrays(np.float64, shape, elements=floats))
    with np.errstate(all="ignore"):
        return values.astype(dtype)


# Anything a user may pass for one argument.
argument = st.one_of(any_array(), st.none(), floats, st.just("a"), st.just([[1.0], [1.0, 2.0]]),
                     st.lists(floats, max_size=3))


def refused_or_answered(call):
    try:
        return call()
    except (ValueError, TypeError) as e:
        assert str(e), "an error without a message"
        return None


@SETTINGS
@given(Q=argument, q=argument, G=argument, h=argument, lower=argument, upper=argument,
       norm_bound=argument, backend=st.sampled_from(["auto", "clarabel", "fast"]))
def test_solve_answers_or_refuses_any_arguments(Q, q, G, h, lower, upper, norm_bound, backend):
    out = refused_or_answered(lambda: amcbf.qp.solve(Q, q, G, h, lower, upper, norm_bound,
                                                     backend=backend, threads=1))
    if out is not None:
        u, status = out
        statuses = [status] if isinstance(status, str) else status
        assert all(s in amcbf.qp.STATUSES for s in statuses)
        assert np.asarray(u).dtype == np.float64


@SETTINGS
@given(q=argument, G=argument, h=argument, grad_u=argument)
def test_vjp_answers_or_refuses_any_arguments(q, G, h, grad_u):
    Q = 2.0 * np.eye(2)
    out = refused_or_answered(lambda: amcbf.qp.vjp(Q, q, G, h, None, None, None, grad_u,
                                                   threads=1))
    if out is not None:
        assert out["status"] in amcbf.qp.STATUSES or all(
            s in amcbf.qp.STATUSES for s in out["status"])


# Eighths in [-2, 2]: well-scaled rows (see test_a_badly_scaled_row_is_a_status).
eighths = st.integers(-16, 16).map(lambda k: k / 8.0)


@st.composite
def valid_problem(draw):
    """A strictly convex QP with a feasible point at 0 (h >= 0), n in 1..4, m in 0..4."""
    n, m = draw(st.integers(1, 4)), draw(st.integers(0, 4))
    A = draw(hnp.arrays(np.float64, (n, n), elements=eighths))
    Q = A @ A.T + 0.5 * np.eye(n)
    q = draw(hnp.arrays(np.float64, (n,), elements=st.floats(-3.0, 3.0)))
    G = draw(hnp.arrays(np.float64, (m, n), elements=eighths))
    h = draw(hnp.arrays(np.float64, (m,), elements=st.floats(0.0, 2.0)))
    return Q, q, G, h


def test_a_badly_scaled_row_is_a_status_not_a_crash():
    # Found by test_a_valid_problem_is_solved_to_a_feasible_point with rows of any scale: a row
    # of G with a norm of 6e-8 beside rows of norm 1 makes Clarabel stop with a numerical error.
    # The answer is that status and NaN, as documented, not a wrong point or a crash.
    Q = np.diag([0.5, 1.5, 0.5])
    G = np.array([[5.96046448e-08, 0.0, 0.0], [0.0, 1.0, 0.0]])
    u, status = amcbf.qp.solve(Q, -np.ones(3), G, np.zeros(2), threads=1)
    assert status in amcbf.qp.STATUSES
    if status in ("solved", "inaccurate"):
        assert np.all(G @ u <= 1e-6)
    else:
        assert np.all(np.isnan(u))


@SETTINGS
@given(problem=valid_problem())
def test_a_valid_problem_is_solved_to_a_feasible_point(problem):
    Q, q, G, h = problem
    u, status = amcbf.qp.solve(Q, q, G, h, threads=1)
    assert status in ("solved", "inaccurate"), status
    assert np.all(G @ u <= h + 1e-6)
    grads = amcbf.qp.vjp(Q, q, G, h, None, None, None, np.ones(len(q)), threads=1)
    assert all(np.all(np.isfinite(grads[k])) for k in ("Q", "q", "G", "h"))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_a_non_finite_entry_anywhere_is_named(bad):
    Q, q, G, h = 2.0 * np.eye(2), np.zeros(2), np.ones((1, 2)), np.ones(1)
    for name, arrays in (("Q", (Q.copy(), q, G, h)), ("q", (Q, q.copy(), G, h)),
                         ("G", (Q, q, G.copy(), h)), ("h", (Q, q, G, h.copy()))):
        arrays[("Q", "q", "G", "h").index(name)].flat[0] = bad
        with pytest.raises(ValueError, match=name):
            amcbf.qp.solve(*arrays)
