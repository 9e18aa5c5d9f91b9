"""Where the diagnosis starts its candidate fits from (fast: no simulation)."""

import itertools

import numpy as np
import pytest

from halfcar.analysis.diagnose import LEAD_STARTS, effect_grid, effect_starts
from halfcar.effects import get_effect


def test_effect_starts_spread_linearly_or_geometrically_towards_the_far_bound():
    e = get_effect("braking_pitch")  # decel 0.2 in [0, 8]: spans decades
    geo = [float(s.values["decel"]) for s in effect_starts(e, (0.0, 0.5, 1.0))]
    lin = [float(s.values["decel"]) for s in effect_starts(e, (0.0, 0.5, 1.0), geometric=False)]
    assert geo == pytest.approx([0.2, 0.2 * 40 ** 0.5, 8.0])
    assert lin == pytest.approx([0.2, 4.1, 8.0])
    # the parameter that is not fitted stays
    assert all(float(s.values["onset"]) == 0.0 for s in effect_starts(e, (0.0, 0.5)))


def test_effect_grid_is_the_product_of_each_parameters_values():
    e = get_effect("braking_pitch")
    grid = effect_grid(e, LEAD_STARTS, geometric=False)
    along = effect_starts(e, LEAD_STARTS, geometric=False)
    decel = sorted({float(s.values["decel"]) for s in along})
    h = sorted({float(s.values["h_cg"]) for s in along})
    got = sorted((float(s.values["decel"]), float(s.values["h_cg"])) for s in grid)
    assert np.allclose(got, sorted(itertools.product(decel, h)))
    assert len(grid) == len(LEAD_STARTS) ** 2
    # beyond max_points: the starts along the diagonal (all parameters together)
    small = effect_grid(e, LEAD_STARTS, max_points=4, geometric=False)
    assert [s.values for s in small] == [s.values for s in along]
    # a one-parameter effect: its own starts
    one = get_effect("tire_enveloping")
    assert np.allclose(sorted(float(s.values["patch_length"]) for s in effect_grid(one)),
                       sorted(float(s.values["patch_length"]) for s in effect_starts(one)))
