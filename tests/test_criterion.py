"""The one information criterion (halfcar.calibration.criterion): its closed forms, and that it
does not
reward a small gain of a residual far above the noise while a real one still counts."""

import math

import numpy as np
import pytest

from halfcar.analysis.diagnose import THRESHOLD
from halfcar.calibration import criterion
from halfcar.calibration.criterion import autocorrelation_time, delta_bic, dispersion, gaussian_bic


def test_gaussian_bic_is_the_profiled_likelihood_and_every_bic_uses_it(monkeypatch):
    terms = [(100, 4.0), (50, 0.5)]
    want = 100 * math.log(4.0 / 100) + 50 * math.log(0.5 / 50) + 3 * math.log(150)
    assert gaussian_bic(terms, 3) == pytest.approx(want)
    # the diagnosis' and the fit result's BIC are this one definition (one place)
    from halfcar.analysis import diagnose
    from halfcar.calibration import fit

    calls = []
    monkeypatch.setattr(diagnose, "gaussian_bic", lambda t, k, n=None: calls.append("d") or 1.0)
    monkeypatch.setattr(fit, "gaussian_bic", lambda t, k, n=None: calls.append("f") or 2.0)
    assert diagnose.bic({(0, "a"): (10, 1.0)}, 1) == 1.0
    res = fit.FitResult.__new__(fit.FitResult)
    res.residual_ss, res.innovation_ss, res.problem, res.n_samples = [{"a": 1.0}], [], None, 10
    res.names = ["kfs"]
    assert res.bic() == 2.0 and calls == ["d", "f"]


def test_autocorrelation_time_of_white_and_ar1_noise():
    rng = np.random.default_rng(0)
    assert autocorrelation_time(rng.normal(size=4000)) == pytest.approx(1.0, abs=0.15)
    phi = 0.8
    e = np.zeros(40000)
    w = rng.normal(size=e.size)
    for i in range(1, e.size):
        e[i] = phi * e[i - 1] + w[i]
    # closed form (1 + phi) / (1 - phi) = 9
    assert autocorrelation_time(e) == pytest.approx(9.0, rel=0.15)


def _two_models(gain: float, misfit: float, n: int = 900, seed: int = 1):
    """Whitened residuals of a base model and a richer one: unit white noise plus a smooth
    model error of amplitude ``misfit`` (x the noise), of which the richer removes ``gain``."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 30, n)
    err = misfit * np.sin(2 * np.pi * t / 3.0) * np.sqrt(2)
    noise = rng.normal(size=n)
    return noise + err, noise + (1 - gain) * err


def test_a_small_gain_far_above_the_noise_is_not_rewarded():
    base, rich = _two_models(gain=0.02, misfit=3.0)  # 3x the noise, 2 % of it explained
    n, k = base.size, 1
    chi_b, chi_r = float(base @ base), float(rich @ rich)
    # the old profiled criterion calls it very strong evidence ...
    old = n * math.log(chi_r / chi_b) + k * math.log(n)
    assert old < -THRESHOLD
    # ... the over-dispersion-corrected one does not
    c = dispersion([rich], n - k)
    assert c["reduced_chi2"] > 5 and c["tau"] > 5
    assert delta_bic(chi_r, chi_b, k, 0, n, c["c_hat"]) > -THRESHOLD


def test_a_gain_that_reaches_the_noise_is_very_strong_evidence():
    base, rich = _two_models(gain=1.0, misfit=0.5)  # 0.5x the noise, all of it explained
    n = base.size
    c = dispersion([rich], n - 1)
    assert c["c_hat"] == pytest.approx(1.0, abs=0.25)
    assert delta_bic(float(rich @ rich), float(base @ base), 1, 0, n, c["c_hat"]) < -100


def test_weights_are_bic_posterior_probabilities():
    w = criterion.weights({"none": 0.0, "a": -6.0, "b": math.nan})
    assert w["a"] / w["none"] == pytest.approx(math.exp(3.0))
    assert w["b"] == 0.0 and sum(w.values()) == pytest.approx(1.0)
