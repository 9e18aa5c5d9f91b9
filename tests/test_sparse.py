"""Sparse residual regression names the form of a force it was not told about."""

import numpy as np
import pytest

from halfcar.analysis.sparse_terms import axle_residual_forces, explain_residual, stlsq


def _motion(seed=0, n=600):
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 6, n)
    d = 0.01 * np.sin(2 * np.pi * 1.4 * t) * np.exp(-0.3 * t) + 0.001 * rng.normal(size=n)
    v = np.gradient(d, t)
    return t, d, v


def test_stlsq_recovers_sparse_polynomial_exactly():
    x = np.linspace(-1, 1, 200)
    theta = np.column_stack([x, x**2, x**3, np.sin(3 * x)])
    y = 2.0 * x - 0.5 * x**3
    xi = stlsq(theta, y, threshold=0.05)
    np.testing.assert_allclose(xi, [2.0, 0.0, -0.5, 0.0], atol=1e-10)


@pytest.mark.parametrize(("term", "coef"), [("sign(v)", 250.0), ("d^3", 4e7), ("v", 800.0)])
def test_explain_residual_names_the_hidden_rear_force(term, coef):
    from halfcar.analysis.sparse_terms import CANDIDATES

    _, d, v = _motion()
    rear = coef * CANDIDATES[term][0](d, v) + np.random.default_rng(1).normal(0, 2.0, d.size)
    terms = explain_residual(np.zeros_like(d), rear, d, v, d, v)
    assert terms, "no term found"
    assert terms[0].axle == "rear axle"
    assert terms[0].term == term
    assert terms[0].coefficient == pytest.approx(coef, rel=0.1)
    assert terms[0].share > 0.9


def test_axle_forces_reproduce_body_force_and_moment():
    rng = np.random.default_rng(2)
    dF, dM = rng.normal(size=50), rng.normal(size=50)
    m3, I3, lf, lr = 1749.0, 5000.0, 1.3, 1.6
    f, r = axle_residual_forces(dF / m3, dM / I3, m3, I3, lf, lr)
    np.testing.assert_allclose(f + r, dF, atol=1e-12)
    np.testing.assert_allclose(lf * f - lr * r, dM, atol=1e-12)
