"""Against the cvxpylayers reference vectors (crates/qp/tests/data): u and every gradient."""

import json
from pathlib import Path

import numpy as np
import pytest

import amcbf.qp

DATA = Path(__file__).resolve().parents[2] / "qp" / "tests" / "data" / "cbf_qp_cvxpylayers.json"
INSTANCES = json.loads(DATA.read_text())["instances"]
PARTS = ("Q", "q", "G", "h", "lower", "upper", "norm_bound")


@pytest.mark.parametrize("inst", INSTANCES, ids=[i["name"] for i in INSTANCES])
def test_u_and_every_gradient_match_cvxpylayers(inst):
    args = [inst[k] for k in PARTS]
    u, status = amcbf.qp.solve(*args)
    assert status == "solved"
    want = inst["expected"]
    np.testing.assert_allclose(u, want["u"], atol=1e-6, rtol=0)
    grads = amcbf.qp.vjp(*args, inst["grad_u"])
    assert want["grad"], "the reference has gradients"
    for key, value in want["grad"].items():
        np.testing.assert_allclose(grads[key], value, atol=1e-6, rtol=0, err_msg=key)


@pytest.mark.parametrize("inst", INSTANCES, ids=[i["name"] for i in INSTANCES])
def test_a_batch_of_copies_gives_each_instance_the_reference(inst):
    b = 5
    args = [None if inst[k] is None else np.repeat(np.asarray(inst[k], float)[None], b, axis=0)
            for k in PARTS]
    grad_u = np.repeat(np.asarray(inst["grad_u"], float)[None], b, axis=0)
    out = amcbf.qp.vjp(*args, grad_u)
    assert out["status"] == ["solved"] * b
    want = inst["expected"]
    np.testing.assert_allclose(out["u"], np.repeat(np.asarray(want["u"])[None], b, 0), atol=1e-6)
    for key, value in want["grad"].items():
        np.testing.assert_allclose(out[key], np.repeat(np.asarray(value, float)[None], b, 0),
                                   atol=1e-6, err_msg=key)
