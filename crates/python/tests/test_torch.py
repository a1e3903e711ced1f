"""The PyTorch adapter: torch.autograd.gradcheck in float64, single and batched with shared
arguments. PyTorch is not installed by CI (see the README for the separate command)."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import amcbf.qp  # noqa: E402
from amcbf.qp.torch import qp  # noqa: E402
from conftest import random_instance, well_posed_instances  # noqa: E402

PARTS = ("Q", "q", "G", "h", "lower", "upper", "norm_bound")


def tensors(parts):
    return {k: torch.tensor(v, dtype=torch.float64, requires_grad=True)
            for k, v in parts.items() if v is not None}


@pytest.mark.parametrize("kind", ["box", "norm", "plain"])
def test_gradcheck(rng, kind):
    checked = 0
    for parts in well_posed_instances(rng, kind, 10):
        t = tensors(parts)
        names = list(t)
        assert torch.autograd.gradcheck(lambda *xs: qp(**dict(zip(names, xs))),
                                        tuple(t.values()), eps=1e-6, atol=1e-6)
        checked += 1
    assert checked >= 5


def test_gradcheck_of_a_batch_with_shared_arguments(rng):
    insts = [random_instance(rng, kind="box") for _ in range(4)]
    q = torch.tensor(np.stack([p["q"] for p in insts]), requires_grad=True)
    h = torch.tensor(np.stack([p["h"] for p in insts]), requires_grad=True)
    shared = tensors({k: insts[0][k] for k in ("Q", "G", "lower", "upper")})
    assert torch.autograd.gradcheck(
        lambda q, h, Q, G, lo, up: qp(Q, q, G, h, lo, up),
        (q, h, shared["Q"], shared["G"], shared["lower"], shared["upper"]), eps=1e-6, atol=1e-6)


def test_an_infeasible_instance_raises():
    Q, q = torch.eye(2, dtype=torch.float64) * 2, torch.zeros(2, dtype=torch.float64)
    G, h = torch.tensor([[-1.0, 0.0]], dtype=torch.float64), torch.tensor([-2.0], dtype=torch.float64)
    box = (-torch.ones(2, dtype=torch.float64), torch.ones(2, dtype=torch.float64))
    with pytest.raises(amcbf.qp.QpError, match="status infeasible"):
        qp(Q, q, G, h, *box)
    assert abs(float(qp(Q, q, G, h, *box, relax=True)[0]) - 1.0) < 1e-9
