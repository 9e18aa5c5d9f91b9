"""The optimisers against a direct search on known functions; bound warnings."""

import numpy as np
import pytest

from halfcar.doe.design import full_factorial
from halfcar.doe.desirability import Desirability, DesirabilitySet
from halfcar.doe.optimize import bound_warnings, maximize, optimize_direct, optimize_surrogate
from halfcar.doe.pareto import non_dominated
from halfcar.doe.regression import fit


def _two_responses(x):
    x1, x2 = np.atleast_2d(x).T
    return {"y1": 1 + (x1 - 0.5) ** 2 + 0.5 * x2 ** 2,
            "y2": 2 + (x1 + 0.3) ** 2 + (x2 - 0.4) ** 2 + 0.2 * x1 * x2}


def _setup():
    d = full_factorial(2, 3)
    vals = _two_responses(d)
    fits = {k: fit(d, v, ["x1", "x2"], "quadratic", k) for k, v in vals.items()}
    # Targets at the unattainable individual minima: a unique compromise optimum
    # (with Minitab's default targets, the smallest observed values, D = 1 on a plateau).
    des = DesirabilitySet.build([Desirability("y1", "minimize", target=1.0, weight=1.0),
                                 Desirability("y2", "minimize", target=1.9, weight=2.0,
                                              importance=2.0)], vals)
    return d, fits, des


def test_surrogate_optimum_matches_dense_grid_search():
    d, fits, des = _setup()
    opt = optimize_surrogate(fits, des, d)
    g = np.linspace(-1, 1, 801)
    X = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    D = des(_two_responses(X))
    i = np.argmax(D)
    assert opt.D >= D[i] - 1e-9  # at least as good as the grid
    np.testing.assert_allclose(opt.coded, X[i], atol=5e-3)
    assert opt.D == pytest.approx(des(_two_responses(opt.coded))[0], rel=1e-9)
    assert not opt.warnings  # interior optimum


def test_maximize_finds_known_optimum_of_multimodal_function():
    def D(x):
        x = np.atleast_2d(x)
        return np.exp(-20 * np.sum((x - 0.6) ** 2, 1)) + 0.5 * np.exp(-20 * np.sum((x + 0.5) ** 2,
                                                                                    1))
    x, dval, _ = maximize(D, 3, full_factorial(3, 2))
    np.testing.assert_allclose(x, 0.6, atol=1e-4)
    assert dval == pytest.approx(1.0, abs=1e-8)


def test_direct_search_converges_on_known_function():
    _, _, des = _setup()
    opt = optimize_direct(lambda p: des(_two_responses(p)), 2, ["x1", "x2"], levels=7,
                          iterations=6)
    g = np.linspace(-1, 1, 801)
    X = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    best = X[np.argmax(des(_two_responses(X)))]
    np.testing.assert_allclose(opt.coded, best, atol=1e-2)


def test_direct_search_grid_is_capped_and_warm_started():
    """levels^k is capped (a 6-factor search is 3^6 per iteration, not 5^6), and a warm start
    (the surrogate's optimum) is evaluated with the first grid: the search never ends worse
    than its start."""
    from halfcar.doe.optimize import MAX_GRID, direct_levels

    assert direct_levels(4, 5) == 5 and direct_levels(6, 5) == 3 and 3 ** 6 <= MAX_GRID
    assert direct_levels(12, 5) == 2
    peak = np.array([0.37, -0.61, 0.13, 0.9, -0.2, 0.55])
    seen = []

    def D(p):
        seen.append(len(p))
        return np.exp(-np.sum((p - peak) ** 2, axis=1) / 0.002)  # ~0.05 wide in coded units

    cold = optimize_direct(D, 6, list("abcdef"), levels=5, iterations=4)
    assert max(seen) <= MAX_GRID
    assert seen[0] == 3 ** 6
    start = peak + 0.01
    warm = optimize_direct(D, 6, list("abcdef"), levels=5, iterations=4, start=start)
    assert seen[4] == 3 ** 6 + 1  # the start joins the first grid
    assert warm.D >= D(start[None, :])[0] > 0.5 and np.allclose(warm.coded, peak, atol=0.02)
    assert warm.D > cold.D


def test_bound_warning_when_optimum_on_the_box():
    d = full_factorial(2, 3)
    y = 3 + d[:, 0] - 0.2 * d[:, 1] ** 2  # smallest at x1 = -1, x2 = +-1
    fits = {"y": fit(d, y, ["kfs", "br"], "quadratic", "y")}
    des = DesirabilitySet.build([Desirability("y")], {"y": y})
    opt = optimize_surrogate(fits, des, d, pct=[20, 20])
    assert opt.coded[0] == pytest.approx(-1)
    assert any("kfs is on the lower bound" in w and "-20 %" in w for w in opt.warnings)
    assert bound_warnings(np.array([0.2, 0.999999]), ["a", "b"])[0].startswith("b is on the upper")


def test_non_dominated_against_brute_force():
    F = np.random.default_rng(5).random((300, 3))
    F[10] = F[11]  # duplicates: neither dominates the other
    mask = non_dominated(F, block=64)
    for i in range(len(F)):
        dom = np.any(np.all(F <= F[i], 1) & np.any(F < F[i], 1))
        assert mask[i] == (not dom)


def test_worst_case_maximum_matches_dense_grid():
    from halfcar.doe.optimize import maximize_worst

    def D_each(x):
        x = np.atleast_2d(x)
        a = np.exp(-2 * np.sum((x - [0.6, 0.1]) ** 2, 1))
        b = np.exp(-3 * np.sum((x - [-0.4, 0.5]) ** 2, 1))
        c = 0.9 - 0.2 * x[:, 0] ** 2
        return np.stack([a, b, c])

    x, dval, _ = maximize_worst(D_each, 2, full_factorial(2, 3))
    g = np.linspace(-1, 1, 1201)
    X = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    worst = D_each(X).min(0)
    assert dval >= worst.max() - 1e-6
    np.testing.assert_allclose(x, X[np.argmax(worst)], atol=3e-3)
    # At the max-min point the two Gaussians are active and equal.
    a, b, _ = D_each(x)[:, 0]
    assert a == pytest.approx(b, abs=1e-6)
