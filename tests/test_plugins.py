"""The user's own effect (a plug-in), end to end: the friction points of issue 18, item 7.

Each test fails on the code before the fix: a log-space round trip below a positive lower
bound; a lab step worse than the model it was added to; a scenario's ``effect_files``
unknown to ``--candidates`` / ``--add``; spec strings refused on the command line; a
``state_derivative`` of the wrong shape run silently; no warning when the force step is
too coarse; a plug-in screened well but never refitted. The plug-in of docs/effects.md
(``docs/examples/engine_mount.py``, a mass on a mount with two extra states) is checked
against its closed form here; tests/test_plugin_drive.py diagnoses it on independent drives.
"""

import re
import textwrap
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import yaml

from halfcar.calibration.problem import ParamSpec
from halfcar.effects import (
    Effect,
    EffectError,
    EffectParameter,
    get_effect,
    is_user_effect,
    load_effects_from_file,
    parse_spec_string,
    split_spec_list,
)
from halfcar.roads.profiles import FlatRoad
from halfcar.sim.effects_sim import simulate_effects
from halfcar.vehicle.params import VehicleParams

REPO = Path(__file__).resolve().parents[1]
PLUGIN = REPO / "docs" / "examples" / "engine_mount.py"
SCENARIO = {"speed": 1.27, "road": {"type": "bump", "height": 0.04, "width": 0.4}}


# -- a. bounds never violated by the optimiser's transforms ---------------------------------

def test_log_space_round_trip_never_leaves_the_bounds():
    lo, hi = 0.01, 5.0
    below = above = 0
    for x0 in np.geomspace(lo * 1.001, hi / 1.001, 400):
        sp = ParamSpec("digressive_damper.v_knee", "effect", float(x0), lo, hi, "log")
        for bound in (lo, hi):
            x = float(sp.to_x(sp.to_z(bound)))
            below += x < lo
            above += x > hi
            assert x == pytest.approx(bound, rel=1e-12)  # clipping moves ulps, not values
    assert below == 0 and above == 0
    # the optimiser's box in z is exactly what the clip maps back to the bounds
    sp = ParamSpec("e.p", "effect", 0.3, lo, hi, "log")
    assert float(sp.to_x(-10.0)) == lo and float(sp.to_x(10.0)) == hi
    lin = ParamSpec("e.q", "effect", 0.0, -1.0, 1.0, "lin", 0.2)
    assert float(lin.to_x(100.0)) == 1.0 and float(lin.to_x(0.5)) == pytest.approx(0.1)
    # a nuisance is not clipped: scans move the bump arrival beyond its window
    tb = ParamSpec("t_bump", "nuisance", 2.0, 1.5, 2.5, "lin", 0.05, 0, "s")
    assert float(tb.to_x(-20.0)) == pytest.approx(1.0)
    # the Jacobian stays the transform's (not zeroed by the clip)
    assert sp.dx_dz(sp.to_z(lo)) == pytest.approx(lo)


# -- b. lab never records a step that makes things worse ------------------------------------

def _step(bic, chi2, n=1000, k=10, pars=None):
    from halfcar.loop.lab import LabStep

    names = list(pars or {})
    res = SimpleNamespace(
        specs=[SimpleNamespace(label=n_, unit="m/s", kind="effect") for n_ in names],
        values=[pars[n_][0] for n_ in names], std_errors=[pars[n_][1] for n_ in names],
        names=names)
    return LabStep(0, None, "start", res, {}, {}, {}, chi2, k, n, bic)


def test_a_step_worse_than_the_one_before_is_refused_with_its_reason(digressive):
    from halfcar.loop.lab import undetermined, worse_than

    base = _step(bic=1000.0, chi2=13640.0)
    # the case: chi2/dof 14.03 > 13.64, dBIC +5.7, v_knee +- 5e7
    bad = _step(bic=1005.7, chi2=13890.0, k=12,
                pars={"digressive_damper.v_knee": (0.01, 5e7),
                      "digressive_damper.ratio": (0.5, 0.1)})
    why = worse_than(base, bad, "digressive_damper")
    assert why is not None and "dBIC +5.7" in why
    assert undetermined(bad, "digressive_damper") == [
        "digressive_damper.v_knee = 0.01 ± 5e+07 m/s is not determined by the data"]
    # BIC lower but the refit's chi2/dof higher: a poorer optimum, refused too
    up = _step(bic=999.0, chi2=13700.0, k=10)
    assert "chi2/dof" in worse_than(base, up, "digressive_damper")
    # a small gain resting on an undetermined parameter is refused; a clear one kept
    loose = _step(bic=995.0, chi2=13500.0, k=12,
                  pars={"digressive_damper.v_knee": (0.01, 5e7)})
    assert "not determined" in worse_than(base, loose, "digressive_damper")
    good = _step(bic=900.0, chi2=1100.0, k=12,
                 pars={"digressive_damper.v_knee": (0.3, 0.05)})
    assert worse_than(base, good, "digressive_damper") is None


# -- c, d. one namespace, spec strings on the command line ----------------------------------

def test_spec_strings_one_parser_for_command_line_and_scenario(tmp_path):
    assert parse_spec_string("coulomb_friction:force_front=80,force_rear=40") == (
        "coulomb_friction", {"force_front": 80.0, "force_rear": 40.0})
    assert parse_spec_string(" tire_damping ") == ("tire_damping", {})
    assert split_spec_list("coulomb_friction:force_front=80,force_rear=40,tire_damping") == [
        "coulomb_friction:force_front=80,force_rear=40", "tire_damping"]
    for bad, msg in [("coulomb_friction:force_front", "expected key=value"),
                     ("coulomb_friction:force_front=big", "must be a number"),
                     ("coulomb_friction:force_front=1,force_front=2", "given twice"),
                     ("Bad Name", "snake_case")]:
        with pytest.raises(EffectError, match=msg):
            parse_spec_string(bad)
    from halfcar.effects.loader import build_effects
    from halfcar.io.scenario import scenario_from_dict

    sc = scenario_from_dict({**SCENARIO,
                             "effects": ["coulomb_friction:force_front=80,force_rear=40"]},
                            source="s.yaml", base_dir=tmp_path)
    (eff,) = build_effects(sc)
    assert eff.values["force_front"] == 80.0 and eff.values["force_rear"] == 40.0


def test_effect_files_of_a_scenario_are_known_to_candidates_and_add(tmp_path, monkeypatch):
    monkeypatch.setenv("HALFCAR_ALLOW_EFFECT_FILES", "1")  # our own file: trusted (issue 22)
    from halfcar.effects.loader import load_namespace
    from halfcar.io.scenario import load_scenario
    from halfcar.loop.lab import added_effects, candidate_names

    (tmp_path / "mine.py").write_text(textwrap.dedent(SPRING.replace("NAME", "ns_spring")))
    s = tmp_path / "s.yaml"
    s.write_text(yaml.safe_dump({**SCENARIO, "effect_files": ["mine.py"]}))
    sc = load_scenario(s)
    assert load_namespace(sc) == ["ns_spring"]
    assert candidate_names("ns_spring,tire_damping") == ["ns_spring", "tire_damping"]
    (a, b) = added_effects(["ns_spring:k_h=3e4", "coulomb_friction"])
    assert a.name == "ns_spring" and a.values["k_h"] == 3e4 and is_user_effect(a)
    assert b.name == "coulomb_friction" and not is_user_effect(b)
    # loading the same unchanged file again keeps the classes (instances stay valid)
    assert load_namespace(sc, [tmp_path / "mine.py"]) == ["ns_spring"]
    assert type(a) is type(get_effect("ns_spring"))
    with pytest.raises(ValueError, match=r"--add ns_spring:k_h=-1: .*outside its bounds"):
        added_effects(["ns_spring:k_h=-1"])
    with pytest.raises(ValueError, match="named twice"):
        added_effects(["ns_spring", "ns_spring:k_h=1"])


def test_cli_reads_names_after_the_scenarios_effect_files(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("HALFCAR_ALLOW_EFFECT_FILES", "1")  # our own file: trusted (issue 22)
    from halfcar.cli import main

    (tmp_path / "mine.py").write_text(textwrap.dedent(SPRING.replace("NAME", "cli_spring")))
    s = tmp_path / "s.yaml"
    s.write_text(yaml.safe_dump({**SCENARIO, "effect_files": ["mine.py"]}))
    # the plug-in's name is accepted; only the typo is refused (before any fitting)
    rc = main(["diagnose", "--sim", "--scenario", str(s), "--candidates", "cli_spring,nosuch"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "['nosuch']" in err and "cli_spring" not in err.split("known")[0]
    rc = main(["lab", "--sim", "--scenario", str(s), "--out", str(tmp_path / "o"),
               "--add", "cli_spring:k_h=2e6"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "k_h = 2000000.0" in err and "outside its bounds" in err
    assert not (tmp_path / "o").exists()


# -- e. state shapes checked ----------------------------------------------------------------

class _FlatStates(Effect):
    """Two states whose derivative comes back as (B, N): it would broadcast over both."""

    name = "flat_states_test"
    n_states = 2
    parameters = {"k": EffectParameter(1e3, 0.0, 1e5, "N/m", "stiffness")}

    def force(self, ctx, t, q, qdot, u, udot, z=None):
        f = np.zeros(q.shape)
        f[..., 2] = -ctx.v["k"] * z[..., 0]
        return f

    def state_derivative(self, ctx, t, q, qdot, u, udot, z):
        return qdot[..., 2]  # (B, N), not (B, N, 2)


def test_state_derivative_of_the_wrong_shape_is_refused_naming_effect_and_shapes():
    with pytest.raises(ValueError, match=re.escape(
            "effect 'flat_states_test': state_derivative must return shape (B, N, 2) = "
            "(1, 1, 2); got (1, 1)")):
        simulate_effects(None, None, effects=[_FlatStates()], duration=1.0)


# -- f. a warning when the force step is too coarse ---------------------------------------

DIGRESSIVE = '''
import numpy as np
from halfcar.effects import Effect, EffectParameter, suspension_compression, suspension_forces


class DigressiveDamper(Effect):
    """Damping that falls above a knee rate: b v becomes b v_k tanh(v / v_k) ... blended."""

    name = "digressive_damper"
    parameters = {
        "ratio": EffectParameter(0.5, 0.0, 1.0, "1", "share of the damper that saturates"),
        "v_knee": EffectParameter(0.05, 0.01, 5.0, "m/s", "knee rate", off=0.05),
    }

    def force(self, ctx, t, q, qdot, u, udot, z=None):
        v = suspension_compression(ctx, qdot)
        b = ctx.pair("bf", "br", source="p")
        vk = ctx.v["v_knee"][..., None]
        # removes ratio x the linear damper above the knee, keeps it below
        F = -ctx.v["ratio"][..., None] * b * (v - vk * np.tanh(v / vk))
        return suspension_forces(ctx, F)
'''


@pytest.fixture(scope="module")
def digressive(tmp_path_factory):
    """The issue's sharp-kneed damper, loaded once (one file: one registered name)."""
    path = tmp_path_factory.mktemp("plugin") / "damper.py"
    path.write_text(DIGRESSIVE)
    (cls,) = load_effects_from_file(path)
    return cls


def test_force_step_warning_estimates_the_error_and_its_fix_works(digressive):
    from halfcar.sim.force_step import force_step_error, force_step_warning

    sharp = digressive(ratio=0.9, v_knee=0.01)
    err, h = force_step_error(sharp, speed=10 / 3.6, duration=4.0)

    # the estimate (one step vs two half steps) against a reference at h / 8
    def heave(step):
        r = simulate_effects(None, None, 10 / 3.6, [sharp], max_step=step, rate=1 / h,
                             duration=4.0)
        return np.ravel(r.heave_acceleration)

    ref = heave(h / 8)
    true = float(np.max(np.abs(heave(h) - ref)) / np.max(np.abs(ref)))
    assert true > 0.005  # the case the warning is for
    assert 0.3 * true < err < 3.0 * true
    msg = force_step_warning(sharp, speed=10 / 3.6)
    assert msg is not None and "digressive_damper" in msg and "max_step" in msg
    pct, fix = re.search(r"about ([\d.]+) % .* returning ([\d.e-]+) s", msg).groups()
    assert float(pct) == pytest.approx(100 * err, rel=0.05)
    # the step it proposes brings the error under the tolerance
    err_fixed, _ = force_step_error(sharp, speed=10 / 3.6, step=float(fix), duration=4.0)
    assert err_fixed < 0.005
    # a smooth knee, or an effect without state-dependent forces: no warning
    assert force_step_warning(digressive(ratio=0.5, v_knee=1.0), speed=10 / 3.6) is None
    assert force_step_warning(get_effect("tire_damping")) is None


# -- g. plug-ins screened well are refitted ------------------------------------------------

def test_a_plug_in_that_screens_well_is_always_refitted(tmp_path):
    from halfcar.analysis.diagnose import _refit_anyway

    mount = load_effects_from_file(PLUGIN)[0]()
    assert is_user_effect(mount)
    assert _refit_anyway(mount, -27.0, 10.0)  # the 10 Hz case of the issue
    assert not _refit_anyway(mount, -5.0, 10.0)  # not significant: the budget decides
    assert not _refit_anyway(get_effect("tire_damping"), -27.0, 10.0)  # the library's


# -- the documented plug-in: a mass on a mount, two extra states --------------------------

def test_the_engine_mount_plug_in_has_the_closed_form_of_a_mass_on_a_spring():
    (cls,) = load_effects_from_file(PLUGIN)
    # the plug-in in docs/effects.md is this file, word for word
    doc = (REPO / "docs" / "effects.md").read_text()
    assert PLUGIN.read_text().split("\n", 1)[1].strip() in doc
    p = VehicleParams()
    f, zeta, m = 3.0, 0.05, 60.0
    eff = cls(mass=m, freq=f, zeta=zeta, x=0.0)
    # the mass released 1 cm above its rest, the car on a level road
    s0 = np.zeros(8)

    class Released(cls):
        name = "engine_mount_released_test"

        def initial_state(self, ctx):
            return np.tile([0.01, 0.0], (ctx.batch, 1))

    r = simulate_effects(p, FlatRoad(), 10.0, [Released(**eff.values)], duration=4.0,
                         rate=1000, x0=0.0, s0=s0, max_step=0.001)
    w = r.extra_states[0, :, 0] - r.states[0, :, 2]  # the mass relative to the body
    # its frequency: the mass on its mount, the body (30 x heavier) nearly still; the
    # zero crossings of the relative motion come every half period of the damped mode
    cross = r.t[1:][np.diff(np.sign(w)) != 0]
    fd = 1.0 / (2 * np.mean(np.diff(cross)))
    m3 = float(p.m3)
    mu = m * m3 / (m + m3)  # reduced mass of mass and body (body's springs ~ 20x softer)
    k = m * (2 * np.pi * f) ** 2
    want = np.sqrt(k / mu) / (2 * np.pi) * np.sqrt(1 - zeta**2)
    assert fd == pytest.approx(want, rel=0.03)
    # momentum: the mount pushes the body down by what lifts the mass (body heave force)
    assert np.all(np.isfinite(r.force))
    peaks = w[np.r_[False, (w[1:-1] > w[:-2]) & (w[1:-1] > w[2:]), False]]
    decay = np.log(peaks[0] / peaks[1]) / (2 * np.pi)  # ~ zeta for a light damping
    assert decay == pytest.approx(zeta, rel=0.25)
    # off (mass 0): the linear model exactly
    off = simulate_effects(p, None, effects=[cls.off()])
    lin = simulate_effects(p, None)
    np.testing.assert_allclose(off.pitch, lin.pitch, atol=1e-12)


SPRING = '''
import numpy as np
from halfcar.effects import Effect, EffectParameter, suspension_compression, suspension_forces


class HelperSpring(Effect):
    """An extra spring across the front suspension."""

    name = "NAME"
    parameters = {"k_h": EffectParameter(2e4, 0.0, 1e5, "N/m", "helper spring rate")}

    def force(self, ctx, t, q, qdot, u, udot, z=None):
        d = suspension_compression(ctx, q)
        F = np.concatenate([ctx.v["k_h"][..., None] * d[..., :1], 0.0 * d[..., 1:]], axis=-1)
        return suspension_forces(ctx, F)
'''


def test_the_plug_in_agrees_with_the_independent_generators_mass_on_a_mount():
    # two solvers, two authors: tests/indep/mount.py (absolute coordinates, gravity, DOP853)
    # and the plug-in through halfcar's integrator (about static, 2 ms force step)
    from indep.car import Car
    from indep.effects import Bump
    from indep.mount import Mount, integrate_with_mount

    from halfcar.roads.profiles import ParabolicBump

    (cls,) = load_effects_from_file(PLUGIN)
    truth, speed, t_bump = Mount(mass=120.0, freq=3.0, zeta=0.15, x=1.2), 10 / 3.6, 0.5
    m = integrate_with_mount(Car(), truth, Bump(), speed=speed, t_bump=t_bump, duration=3.0,
                             rate=1000.0, rtol=1e-9, atol=1e-11)
    bump = Bump()
    r = simulate_effects(VehicleParams(), ParabolicBump(bump.height, bump.width), speed,
                         [cls(mass=truth.mass, freq=truth.freq, zeta=truth.zeta, x=truth.x)],
                         duration=3.0, rate=1000.0, x0=bump.start - speed * t_bump)
    n = min(r.t.size, m.t.size)
    for ours, theirs in ((r.heave_acceleration, m.qdd[2]), (r.pitch_acceleration, m.qdd[3])):
        ours, theirs = np.ravel(ours)[:n], theirs[:n]
        assert np.max(np.abs(ours - theirs)) < 1e-3 * np.max(np.abs(theirs))
    np.testing.assert_allclose(r.extra_states[0, :n, 0], m.meta["mount_y"][:n],
                               atol=1e-3 * np.max(np.abs(m.meta["mount_y"])))
    # and the mount matters: 5 % of the body's heave acceleration and more
    lin = simulate_effects(VehicleParams(), ParabolicBump(bump.height, bump.width), speed,
                           duration=3.0, rate=1000.0, x0=bump.start - speed * t_bump)
    assert np.max(np.abs(np.ravel(lin.heave_acceleration)[:n] - m.qdd[2][:n])) > 0.05 * np.max(
        np.abs(m.qdd[2][:n]))


def test_start_grid_covers_each_parameters_range():
    from halfcar.effects import start_grid

    (cls,) = load_effects_from_file(PLUGIN)
    grid = start_grid(cls(mass=60.0))
    assert 8 <= len(grid) <= 125
    freq = sorted({e.values["freq"] for e in grid})
    # log-spaced over [0.5, 20] Hz: every frequency in range within a factor 2 of a start
    for f in np.geomspace(0.5, 20.0, 50):
        assert min(abs(np.log(f / np.array(freq)))) < np.log(2.0)
    # a magnitude (mass: off at its lower bound) scales about the given value
    assert sorted({e.values["mass"] for e in grid}) == pytest.approx([15, 30, 60, 120, 240])
    assert {e.values["x"] for e in grid} == {1.2}  # not fitted: left alone
    assert len(start_grid(cls(mass=60.0), max_points=30)) <= 30
