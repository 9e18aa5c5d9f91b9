"""Designs: run counts, levels, orthogonality and rotatability; the coded <-> natural map."""

import numpy as np
import pytest

from halfcar.doe.design import (
    FactorSpace,
    box_behnken,
    central_composite,
    full_factorial,
    make_design,
)
from halfcar.doe.regression import model_matrix, model_terms
from halfcar.vehicle.params import VehicleParams


@pytest.mark.parametrize("k,levels", [(2, 2), (3, 3), (4, 3), (2, 5)])
def test_full_factorial_counts_levels_balance(k, levels):
    d = full_factorial(k, levels)
    assert d.shape == (levels ** k, k)
    assert len(np.unique(d, axis=0)) == levels ** k
    expect = np.linspace(-1, 1, levels)
    for j in range(k):
        vals, counts = np.unique(d[:, j], return_counts=True)
        np.testing.assert_allclose(vals, expect)
        assert np.all(counts == levels ** (k - 1))  # balanced


def test_full_factorial_orthogonal_linear_and_interaction_columns():
    d = full_factorial(4, 3, centre_points=2)
    assert d.shape == (83, 4)
    assert np.sum(np.all(d == 0, axis=1)) == 3  # the design centre plus two added
    terms = [t for t in model_terms(4, "interaction")]
    X = model_matrix(d, terms)
    G = X.T @ X
    np.testing.assert_allclose(G - np.diag(np.diag(G)), 0, atol=1e-12)


def test_two_level_factorial_is_orthogonal_for_interaction_model():
    d = full_factorial(3, 2)
    X = model_matrix(d, model_terms(3, "interaction"))
    np.testing.assert_allclose(X.T @ X, 8 * np.eye(X.shape[1]))


def test_face_centred_ccd():
    d = central_composite(4, "face", centre_points=1)
    assert d.shape == (16 + 8 + 1, 4)
    assert set(np.unique(d)) == {-1.0, 0.0, 1.0}
    axial = d[np.sum(d != 0, axis=1) == 1]
    assert len(axial) == 8
    X = model_matrix(d, [(i,) for i in range(4)])
    np.testing.assert_allclose(X.T @ X, 18 * np.eye(4))  # 16 corners + 2 axial per factor


def test_rotatable_ccd_inside_box_and_rotatable():
    k = 3
    d = central_composite(k, "rotatable", centre_points=3)
    assert np.max(np.abs(d)) == pytest.approx(1.0)
    alpha = (2 ** k) ** 0.25
    cube = d[np.all(d != 0, axis=1)]
    np.testing.assert_allclose(np.abs(cube), 1 / alpha)
    # Rotatable: prediction variance depends only on the distance from the centre.
    terms = model_terms(k, "quadratic")
    Xi = np.linalg.inv(model_matrix(d, terms).T @ model_matrix(d, terms))
    r = 0.6
    rng = np.random.default_rng(1)
    dirs = rng.normal(size=(5, k))
    pts = r * dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    F = model_matrix(pts, terms)
    var = np.einsum("ij,jk,ik->i", F, Xi, F)
    np.testing.assert_allclose(var, var[0], rtol=1e-9)


def test_circumscribed_ccd_axial_outside_box():
    d = central_composite(2, "circumscribed", centre_points=1)
    assert np.max(np.abs(d)) == pytest.approx(np.sqrt(2))


@pytest.mark.parametrize("k,runs", [(3, 12), (4, 24), (5, 40)])
def test_box_behnken(k, runs):
    d = box_behnken(k, centre_points=2)
    assert d.shape == (runs + 2, k)
    edge = d[np.any(d != 0, axis=1)]
    assert len(edge) == runs
    assert set(np.unique(d)) == {-1.0, 0.0, 1.0}
    assert not np.any(np.all(np.abs(edge) == 1, axis=1))  # no corners
    # The quadratic model is estimable.
    X = model_matrix(d, model_terms(k, "quadratic"))
    assert np.linalg.matrix_rank(X) == X.shape[1]


def test_design_errors_name_the_problem():
    with pytest.raises(ValueError, match="levels"):
        full_factorial(2, 1)
    with pytest.raises(ValueError, match="Box-Behnken"):
        box_behnken(2)
    with pytest.raises(ValueError, match="design kind"):
        make_design(3, "taguchi")


def test_factor_space_maps_and_vehicles():
    base = VehicleParams(kfs=90_000.0)
    sp = FactorSpace.around(base, ["kfs", "br"], 20)
    np.testing.assert_allclose(sp.to_natural([[-1, 1], [0, 0]]), [[72_000, 6_000],
                                                                   [90_000, 5_000]])
    np.testing.assert_allclose(sp.to_coded(sp.to_natural([[0.3, -0.7]])), [[0.3, -0.7]])
    np.testing.assert_allclose(sp.coded_base(), 0, atol=1e-15)
    v = sp.vehicles(np.array([[1.0, 0.0], [0.0, -1.0]]))
    np.testing.assert_allclose(v.kfs, [108_000, 90_000])
    np.testing.assert_allclose(v.br, [5_000, 4_000])
    np.testing.assert_allclose(v.m3, base.m3)


def test_factor_space_rejects_bad_input():
    with pytest.raises(ValueError, match="'kx'"):
        FactorSpace.around(None, ["kx"])
    with pytest.raises(ValueError, match="range"):
        FactorSpace.around(None, ["kfs"], 150)
    with pytest.raises(ValueError, match="distinct"):
        FactorSpace.around(None, ["kfs", "kfs"])
