"""Road profiles: geometry, ISO 8608 spectra, reproducibility and input checks."""

import numpy as np
import pytest
import scipy.integrate
import scipy.signal

from halfcar.roads.profiles import (
    ISO8608_GD_N0,
    ROAD_TYPES,
    CompositeRoad,
    FlatHump,
    FlatRoad,
    ISO8608Road,
    ParabolicBump,
    Pothole,
    Ramp,
    RoundCushion,
    Sine,
    Step,
    road_from_dict,
    wheel_inputs,
)


def test_bump_geometry():
    b = ParabolicBump(height_m=0.04, width=0.40, start=5.0)
    assert b(5.2) == pytest.approx(0.04, rel=1e-15)  # apex mid-way
    assert b(5.1) == pytest.approx(0.75 * 0.04, rel=1e-14)  # parabola: 4 xi (1 - xi)
    assert b(5.0) == 0.0 and b(5.4) == pytest.approx(0.0, abs=1e-17)
    x = np.linspace(0, 10, 100001)
    h = b(x)
    assert np.all(h[(x < 5.0) | (x > 5.4)] == 0) and np.all(h >= 0)
    assert np.all(h[(x > 5.0) & (x < 5.4)] > 0)
    assert h.max() == pytest.approx(0.04, rel=1e-6)
    # Area of a parabolic arc: 2/3 * height * width.
    area = scipy.integrate.quad(lambda s: float(b(s)), 4.9, 5.5, points=[5.0, 5.4])[0]
    assert area == pytest.approx(2 / 3 * 0.04 * 0.40, rel=1e-10)
    assert b.features == [(5.0, 5.4)]
    # Moved and scaled bumps are the same shape.
    b2 = ParabolicBump(height_m=0.08, width=0.8, start=-1.0)
    np.testing.assert_allclose(b2(-1.0 + 2 * (x - 5.0)), 2 * h, atol=1e-17)


def test_step_and_sine():
    s = Step(height_m=0.1, at=1.0)
    np.testing.assert_array_equal(s([0.0, 0.999, 1.0, 7.0]), [0, 0, 0.1, 0.1])
    w = Sine(amplitude=0.02, wavelength=4.0, start=1.0)
    np.testing.assert_allclose(w([0.0, 1.0, 2.0, 3.0, 5.0]), [0, 0, 0.02, 0, 0], atol=1e-17)


def test_iso8608_class_levels_are_the_standard_table():
    # ISO 8608:2016 Table 1, geometric mean of Gd(n0 = 0.1 cycles/m), 1e-6 m^3.
    table = {"A": 16, "B": 64, "C": 256, "D": 1024, "E": 4096, "F": 16384, "G": 65536,
             "H": 262144}
    assert set(ISO8608_GD_N0) == set(table)
    for cls, value in table.items():
        assert ISO8608_GD_N0[cls] == pytest.approx(value * 1e-6, rel=1e-15)
        assert ISO8608Road(cls).psd_n0 == pytest.approx(value * 1e-6, rel=1e-15)
    assert ISO8608Road("c").psd_n0 == ISO8608Road("C").psd_n0


@pytest.fixture(scope="module")
def long_road():
    dx = 0.05
    x = np.arange(0.0, 4000.0, dx)
    road = ISO8608Road("C", seed=3, start=-10.0)
    return road, x, road(x), dx


def test_iso8608_profile_psd_matches_standard(long_road):
    road, x, h, dx = long_road
    n, G = scipy.signal.welch(h, fs=1 / dx, nperseg=2**14)  # one-sided, m^3
    n, G = n[1:], G[1:]
    gd = road.psd_n0 * (n / 0.1) ** -2.0
    # Power in octave bands (robust to the sum-of-cosines' line spectrum): within 10 %.
    edges = 0.025 * 2.0 ** np.arange(7)  # 0.025 .. 1.6 cycles/m
    level = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        band = (n >= lo) & (n < hi)
        measured = scipy.integrate.trapezoid(G[band], n[band])
        expected = scipy.integrate.trapezoid(gd[band], n[band])
        assert measured == pytest.approx(expected, rel=0.10), (lo, hi)
        level.append(measured / (n[band][-1] - n[band][0]))
    # For n^-2 an octave's mean PSD equals the PSD at its geometric centre, so a fit of
    # the band means recovers the waviness 2 and the class level Gd(n0).
    centre = np.sqrt(edges[:-1] * edges[1:])
    slope, icpt = np.polyfit(np.log(centre / 0.1), np.log(level), 1)
    assert slope == pytest.approx(-2.0, abs=0.1)
    assert np.exp(icpt) == pytest.approx(road.psd_n0, rel=0.15)
    # Variance = the PSD's integral over the generated band.
    var = road.psd_n0 * 0.1**2 * (1 / road.n_min - 1 / road.n_max)
    assert np.var(h) == pytest.approx(var, rel=0.15)


def test_iso8608_seeded_and_scaled_by_class():
    x = np.linspace(0, 200, 2001)
    a, b = ISO8608Road("C", seed=1)(x), ISO8608Road("C", seed=1)(x)
    np.testing.assert_array_equal(a, b)
    assert np.max(np.abs(a - ISO8608Road("C", seed=2)(x))) > 1e-3
    # One class up is 4x the PSD: twice the amplitude, same phases.
    np.testing.assert_allclose(ISO8608Road("D", seed=1)(x), 2 * a, rtol=1e-12, atol=1e-15)
    # Flat before the start, faded in over 2 m.
    r = ISO8608Road("E", seed=0, start=10.0)
    assert np.all(r(np.linspace(-5, 10, 100)) == 0) and np.abs(r(np.linspace(12, 30, 50))).max() > 0


def test_wheel_inputs_rear_is_wheelbase_behind():
    road = ISO8608Road("D", seed=4)
    xf = np.linspace(0, 50, 501)
    u = wheel_inputs(road, xf, 2.5)
    np.testing.assert_array_equal(u[:, 0], road(xf))
    np.testing.assert_array_equal(u[:, 1], road(xf - 2.5))
    np.testing.assert_allclose(u[25:, 1], u[:-25, 0], atol=1e-14)  # 2.5 m = 25 samples


def test_road_from_dict_round_trip():
    for road in (ParabolicBump(0.05, 0.3, 2.0), Step(0.1, 3.0), Sine(0.01, 2.0, 1.0),
                 ISO8608Road("B", seed=5, start=1.0), Ramp(-0.1, 0.2, 1.0),
                 FlatHump(0.08, 0.8, 2.5, 3.0), RoundCushion(0.07, 1.5, 2.0),
                 Pothole(0.04, 0.6, 4.0), FlatRoad(),
                 CompositeRoad((ParabolicBump(start=1.0), Pothole(start=5.0),
                                Step(-0.02, at=9.0)))):
        again = road_from_dict(road.to_dict())
        x = np.linspace(-1, 20, 301)
        np.testing.assert_array_equal(again(x), road(x))


@pytest.mark.parametrize("make, match", [
    (lambda: ParabolicBump(height_m=-0.04), "bump height"),
    (lambda: ParabolicBump(width=0.0), "bump width"),
    (lambda: ParabolicBump(start=float("nan")), "bump start"),
    (lambda: Step(height_m=float("nan")), "step height"),
    (lambda: Step(at="one"), "step position"),
    (lambda: Sine(wavelength=-2.0), "sine wavelength"),
    (lambda: Sine(amplitude=float("inf")), "sine amplitude"),
    (lambda: ISO8608Road("Z"), "A-H"),
    (lambda: ISO8608Road("C", seed=None), "seed"),
    (lambda: ISO8608Road("C", n_min=1.0, n_max=0.5), "n_min < n_max"),
    (lambda: ISO8608Road("C", n_waves=0), "n_waves"),
    (lambda: road_from_dict({"type": "speedbump"}), "unknown road type 'speedbump'"),
    (lambda: Pothole(depth=-0.02), "pothole depth"),
    (lambda: Pothole(width=0), "pothole width"),
    (lambda: FlatHump(ramp=0.0), "hump ramp"),
    (lambda: FlatHump(plateau=-1.0), "hump plateau"),
    (lambda: FlatHump(height_m=float("nan")), "hump height"),
    (lambda: RoundCushion(width=-1.0), "cushion width"),
    (lambda: Ramp(height_m=0.0), "ramp height"),
    (lambda: Ramp(length=0.0), "ramp length"),
    (lambda: CompositeRoad(()), "at least one part"),
    (lambda: CompositeRoad((Sine(),)), "part 0"),
    (lambda: road_from_dict({"type": "composite", "parts": []}), "parts"),
    (lambda: road_from_dict({"type": "composite", "parts": [{"type": "hump", "rmp": 1}]}),
     "rmp"),
    (lambda: road_from_dict({"type": "composite", "parts": [{"type": "sine"}]}), "part 0"),
    (lambda: road_from_dict({"type": "bump", "hieght": 0.1}), "hieght"),
    (lambda: wheel_inputs(Step(), np.zeros(3), -1.0), "wheelbase"),
])
def test_bad_road_input_raises_clear_error(make, match):
    with pytest.raises(ValueError, match=match):
        make()


# -- the piecewise-polynomial shapes --------------------------------------------------------
def _continuity_jumps(road, x_breaks, eps=1e-9):
    return np.array([abs(road(b + eps) - road(b - eps)) for b in x_breaks])


def test_flat_hump_geometry():
    h = FlatHump(height_m=0.075, ramp=0.9, plateau=3.0, start=2.0)
    assert h.length == pytest.approx(4.8)
    assert h.features == [(2.0, 6.8)]
    x = np.linspace(0, 9, 90001)
    y = h(x)
    assert y.max() == pytest.approx(0.075, rel=1e-12)
    np.testing.assert_allclose(h([2.0, 2.45, 2.9, 4.0, 5.9, 6.35, 6.8, 7.0]),
                               [0, 0.0375, 0.075, 0.075, 0.075, 0.0375, 0, 0], atol=1e-15)
    assert np.all(y[(x < 2.0) | (x > 6.8)] == 0)
    assert np.all(_continuity_jumps(h, h.pieces()[0]) < 1e-9)  # continuous at every kink
    area = scipy.integrate.quad(h, 1.0, 8.0, points=list(h.pieces()[0]))[0]
    assert area == pytest.approx(0.075 * (3.0 + 0.9), rel=1e-10)  # trapezoid
    tri = FlatHump(height_m=0.05, ramp=0.5, plateau=0.0, start=0.0)
    assert tri(0.5) == pytest.approx(0.05) and tri(1.0) == pytest.approx(0.0, abs=1e-17)


def test_round_cushion_geometry():
    c = RoundCushion(height_m=0.06, width=1.8, start=1.0)
    assert c(1.9) == pytest.approx(0.06, rel=1e-14)
    x = np.linspace(0, 4, 40001)
    y = c(x)
    assert y.max() == pytest.approx(0.06, rel=1e-8) and np.all(y >= -1e-18)
    assert np.all(y[(x < 1.0) | (x > 2.8)] == 0)
    # tangent entry and exit: the slope vanishes at both edges, the height is continuous
    slope = np.gradient(y, x)
    for edge in (1.0, 2.8):  # ~ curvature x grid step, against a peak slope near 0.1
        assert abs(slope[np.searchsorted(x, edge)]) < 1e-3 * np.abs(slope).max()
    assert np.all(_continuity_jumps(c, [1.0, 2.8]) < 1e-12)
    area = scipy.integrate.quad(c, 0.5, 3.5, points=[1.0, 2.8])[0]
    assert area == pytest.approx(8 / 15 * 0.06 * 1.8, rel=1e-10)
    assert c.degree == 4


def test_pothole_is_the_bump_upside_down():
    p = Pothole(depth=0.03, width=0.5, start=4.0)
    b = ParabolicBump(height_m=0.03, width=0.5, start=4.0)
    x = np.linspace(3, 5, 2001)
    np.testing.assert_allclose(p(x), -b(x), rtol=0, atol=1e-16)
    assert p(4.25) == pytest.approx(-0.03, rel=1e-14)
    assert p.features == [(4.0, 4.5)]


def test_ramp_and_kerbs():
    r = Ramp(height_m=-0.12, length=0.3, start=1.0)  # a chamfered kerb down
    np.testing.assert_allclose(r([0.0, 1.0, 1.15, 1.3, 10.0]), [0, 0, -0.06, -0.12, -0.12],
                               atol=1e-16)
    up = Step(height_m=0.12, at=2.0)
    down = Step(height_m=-0.12, at=2.0)
    np.testing.assert_array_equal(up([1.9, 2.0, 5.0]), [0, 0.12, 0.12])
    np.testing.assert_array_equal(down([1.9, 2.0, 5.0]), [0, -0.12, -0.12])
    assert up.degree == 0 and r.degree == 1


def test_composite_is_the_sum_of_its_parts():
    parts = (ParabolicBump(start=1.0), Pothole(depth=0.02, width=0.4, start=1.2),
             FlatHump(start=3.0), RoundCushion(start=9.0), Step(-0.03, at=12.0),
             Ramp(0.03, 0.5, 14.0))
    c = CompositeRoad(parts)
    x = np.linspace(0, 16, 160001)
    np.testing.assert_allclose(c(x), sum(p(x) for p in parts), rtol=0, atol=1e-15)
    assert c.features == sorted(f for p in parts for f in p.features)
    assert c.degree == 4
    again = road_from_dict(c.to_dict())
    np.testing.assert_array_equal(again(x), c(x))


def test_every_road_type_is_buildable_from_a_dict():
    for kind in ROAD_TYPES:
        d = {"type": kind}
        if kind == "composite":
            d["parts"] = [{"type": "bump"}, {"type": "pothole", "start": 8.0}]
        assert road_from_dict(d).to_dict()["type"] == kind
