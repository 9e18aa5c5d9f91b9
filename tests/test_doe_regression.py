"""Regression: exact recovery of known polynomials, PRESS by brute force, ANOVA, lack-of-fit."""

import numpy as np
import pytest
import scipy.stats

from halfcar.doe.design import full_factorial
from halfcar.doe.regression import add_noise, fit, model_matrix, model_terms, term_name

NAMES = ["a", "b", "c"]


def _poly(x):
    a, b, c = x.T
    return 2.0 + 0.5 * a - 1.5 * b + 0.25 * c + 0.8 * a * a - 0.3 * c * c + 1.1 * a * b \
        - 0.4 * b * c


def test_quadratic_recovers_known_polynomial_exactly():
    d = full_factorial(3, 3)
    f = fit(d, _poly(d), NAMES, "quadratic", "y")
    coef = dict(zip([term_name(t, NAMES) for t in f.terms], f.coef, strict=True))
    want = {"Constant": 2.0, "a": 0.5, "b": -1.5, "c": 0.25, "a^2": 0.8, "b^2": 0.0,
            "c^2": -0.3, "a*b": 1.1, "a*c": 0.0, "b*c": -0.4}
    for k, v in want.items():
        assert coef[k] == pytest.approx(v, abs=1e-10), k
    assert f.r2 == pytest.approx(1.0)
    x = np.random.default_rng(0).uniform(-1, 1, (20, 3))
    np.testing.assert_allclose(f.predict(x), _poly(x), atol=1e-10)


def test_interaction_model_on_two_levels_recovers_and_quadratic_refused():
    d = full_factorial(3, 2)
    y = 1.0 + 2.0 * d[:, 0] - d[:, 1] * d[:, 2]
    f = fit(np.vstack([d, np.zeros((1, 3))]), np.r_[y, 1.0], NAMES, "interaction")
    np.testing.assert_allclose(f.coef, [1, 2, 0, 0, 0, 0, -1], atol=1e-12)
    with pytest.raises(ValueError, match="3 levels"):
        fit(d, y, NAMES, "quadratic")


def test_statistics_against_independent_computation():
    rng = np.random.default_rng(3)
    d = full_factorial(3, 3)
    y = _poly(d) + 0.05 * rng.standard_normal(len(d))
    f = fit(d, y, NAMES, "quadratic")
    X = model_matrix(d, model_terms(3, "quadratic"))
    n, p = X.shape
    # PRESS by brute-force leave-one-out refits.
    press = 0.0
    for i in range(n):
        keep = np.arange(n) != i
        b, *_ = np.linalg.lstsq(X[keep], y[keep], rcond=None)
        press += (y[i] - X[i] @ b) ** 2
    sst = np.sum((y - y.mean()) ** 2)
    assert f.press == pytest.approx(press, rel=1e-9)
    assert f.r2_pred == pytest.approx(1 - press / sst, rel=1e-9)
    b, *_ = np.linalg.lstsq(X, y, rcond=None)
    sse = np.sum((y - X @ b) ** 2)
    assert f.r2 == pytest.approx(1 - sse / sst)
    assert f.r2_adj == pytest.approx(1 - (sse / (n - p)) / (sst / (n - 1)))
    # p-value of one coefficient from its t statistic.
    cov = sse / (n - p) * np.linalg.inv(X.T @ X)
    t = b[1] / np.sqrt(cov[1, 1])
    assert f.table.loc["a", "P"] == pytest.approx(2 * scipy.stats.t.sf(abs(t), n - p), rel=1e-6)
    # Adjusted SS of a linear term in an orthogonal 3-level design: b^2 * sum(x^2).
    an = f.anova.set_index("Source")
    assert an.loc["  b", "Adj SS"] == pytest.approx(b[2] ** 2 * np.sum(d[:, 1] ** 2), rel=1e-9)
    assert an.loc["Total", "Adj SS"] == pytest.approx(sst)
    assert an.loc["Model", "Adj SS"] + an.loc["Error", "Adj SS"] == pytest.approx(sst)


def test_lack_of_fit_not_testable_without_noise_and_correct_with_noise():
    d = full_factorial(2, 3, centre_points=3)  # the centre appears 4 times
    y_true = np.exp(0.8 * d[:, 0]) + d[:, 1] ** 3  # not quadratic
    f = fit(d, y_true, ["a", "b"], "quadratic")
    assert not f.lack_of_fit.testable and "deterministic" in f.lack_of_fit.reason
    f0 = fit(full_factorial(2, 3), np.exp(full_factorial(2, 3)[:, 0]), ["a", "b"], "linear")
    assert not f0.lack_of_fit.testable and "replicated" in f0.lack_of_fit.reason
    y = add_noise(y_true, 0.02, seed=4)
    f = fit(d, y, ["a", "b"], "quadratic")
    lof = f.lack_of_fit
    assert lof.testable and lof.df_pe == 3 and lof.df_lof == 9 - 6
    centre = np.all(d == 0, axis=1)
    ss_pe = np.sum((y[centre] - y[centre].mean()) ** 2)
    assert lof.ss_pe == pytest.approx(ss_pe)
    assert lof.f == pytest.approx((lof.ss_lof / 3) / (ss_pe / 3))


def test_bad_input():
    d = full_factorial(2, 3)
    with pytest.raises(ValueError, match="NaN"):
        fit(d, np.full(9, np.nan), ["a", "b"])
    with pytest.raises(ValueError, match="model"):
        fit(d, np.ones(9), ["a", "b"], "cubic")
