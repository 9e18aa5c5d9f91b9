"""Derringer-Suich desirability against hand-computed values."""

import numpy as np
import pytest

from halfcar.doe.desirability import Desirability, DesirabilitySet, composite


def test_minimise_hand_values():
    d = Desirability("y", "minimize", target=1.0, upper=3.0, weight=2.0)
    # (U - y) / (U - T) = 0.5 at y = 2 -> 0.25; 0.75 at 1.5 -> 0.5625.
    np.testing.assert_allclose(d([0.0, 1.0, 1.5, 2.0, 3.0, 4.0]),
                               [1, 1, 0.5625, 0.25, 0, 0])


def test_maximise_hand_values():
    d = Desirability("y", "max", lower=10.0, target=20.0, weight=0.5)
    np.testing.assert_allclose(d([5, 12.5, 20, 30]), [0, 0.5, 1, 1])


def test_target_two_sided_with_different_weights():
    d = Desirability("y", "target", lower=0.0, target=4.0, upper=6.0, weight=1.0,
                     weight_upper=3.0)
    # Below: y/4; above: ((6 - y)/2)^3.
    np.testing.assert_allclose(d([-1, 1, 4, 5, 6, 7]), [0, 0.25, 1, 0.125, 0, 0])


def test_composite_weighted_geometric_mean():
    # (0.25^1 * 0.6^3)^(1/4)
    assert composite([[0.25, 0.6]], [1, 3])[0] == pytest.approx((0.25 * 0.6 ** 3) ** 0.25)
    assert composite([[0.0, 1.0]])[0] == 0.0
    assert composite([[0.49, 0.49]])[0] == pytest.approx(0.49)


def test_defaults_from_observed_like_minitab():
    obs = {"a": np.array([3.0, 5.0, 4.0]), "b": np.array([1.0, 2.0, 0.5])}
    ds = DesirabilitySet.build([{"response": "a", "goal": "minimize"},
                                Desirability("b", "maximize", importance=2.0)], obs)
    a, b = ds.items
    assert (a.target, a.upper) == (3.0, 5.0)
    assert (b.lower, b.target) == (0.5, 2.0)
    vals = {"a": np.array([4.0]), "b": np.array([1.25])}
    np.testing.assert_allclose(ds.individual(vals), [[0.5, 0.5]])
    assert ds(vals)[0] == pytest.approx(0.5)


def test_errors_name_the_response():
    with pytest.raises(ValueError, match="pitchy.*goal"):
        Desirability("pitchy", "smallest")
    with pytest.raises(ValueError, match="acc.*target < upper"):
        Desirability("acc", "minimize", target=3.0, upper=2.0).resolved()
    with pytest.raises(ValueError, match="weight"):
        Desirability("acc", weight=0.0)
    with pytest.raises(ValueError, match="target value"):
        Desirability("acc", "target").resolved(np.array([1.0, 2.0]))
