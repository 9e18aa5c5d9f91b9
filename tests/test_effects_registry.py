"""The effect base class and registry: names, bounds, specs, and a user's own effect file."""

import textwrap

import numpy as np
import pytest

from halfcar import VehicleParams, simulate
from halfcar.effects import (
    Effect,
    EffectError,
    EffectParameter,
    available_effects,
    effect_class,
    effect_from_spec,
    effects_from_specs,
    get_effect,
    load_effects_from_file,
    register_effect,
    registry,
)
from halfcar.sim.effects_sim import simulate_effects

NINE = {"tire_damping", "damper_asymmetry", "coulomb_friction", "progressive_spring",
        "tire_enveloping", "wheel_liftoff", "sensor_offset", "sensor_tilt", "braking_pitch"}


def test_the_nine_effects_are_registered_with_documented_bounded_parameters():
    assert NINE <= set(available_effects())
    assert {n: effect_class(n) for n in NINE}.items() <= registry().items()
    for name in NINE:
        cls = effect_class(name)
        assert cls.name == name
        assert len((cls.__doc__ or "").split()) > 20, f"{name} needs a docstring on its physics"
        assert cls.parameters, name
        for pname, spec in cls.parameters.items():
            assert spec.lower <= spec.off <= spec.upper, (name, pname)
            assert spec.lower <= spec.default <= spec.upper, (name, pname)
            assert spec.unit and spec.doc, (name, pname)
        # Defaults are a real effect (a fit's start), ``off`` switches it off.
        assert not cls().is_off, name
        assert cls.off().is_off, name


def test_out_of_bounds_value_names_effect_parameter_value_and_bounds():
    with pytest.raises(EffectError) as exc:
        get_effect("coulomb_friction", force_front=-5.0)
    msg = str(exc.value)
    for part in ("coulomb_friction", "force_front", "-5.0", "0.0", "2000.0", "N"):
        assert part in msg
    with pytest.raises(EffectError, match="outside its bounds"):
        get_effect("tire_enveloping", patch_length=np.array([0.1, 2.0]))
    with pytest.raises(EffectError, match="must be a number"):
        get_effect("sensor_tilt", pitch="steep")
    with pytest.raises(EffectError, match=r"unknown parameter\(s\) \['k'\].*known"):
        get_effect("tire_damping", k=1.0)
    with pytest.raises(EffectError, match="unknown effect 'tyre_squeal'; available: "):
        get_effect("tyre_squeal")


def test_specs_from_the_command_line_and_the_scenario():
    a = effect_from_spec("coulomb_friction:force_front=80, force_rear=40")
    b = effect_from_spec({"name": "coulomb_friction", "force_front": 80, "force_rear": 40})
    c = effect_from_spec({"coulomb_friction": {"force_front": 80, "force_rear": 40}})
    d = effect_from_spec({"name": "coulomb_friction",
                          "values": {"force_front": 80, "force_rear": 40}})  # scenario form
    assert a == b == c == d
    assert a.values["force_front"] == 80.0 and a.values["v_eps"] == 0.02
    assert effect_from_spec("tire_damping") == get_effect("tire_damping")
    with pytest.raises(EffectError, match="key=value"):
        effect_from_spec("tire_damping:c_front")
    with pytest.raises(EffectError, match="given more than once"):
        effects_from_specs(["tire_damping", "tire_damping:c_front=3"])
    # replace/to_dict round trip keeps every value.
    e = a.replace(force_rear=10.0)
    assert effect_from_spec(e.to_dict()) == e and e.values["force_front"] == 80.0


def test_registering_a_second_class_under_a_taken_name_is_refused():
    class Clash(Effect):
        name = "tire_damping"
        parameters = {}

    with pytest.raises(EffectError, match="already registered"):
        register_effect(Clash)

    class NoName(Effect):
        parameters = {}

    with pytest.raises(EffectError, match="snake_case"):
        register_effect(NoName)


USER_EFFECT = '''
"""A helper spring on the front axle, in parallel with the main spring."""
import numpy as np

from halfcar.effects import Effect, EffectParameter, suspension_compression, suspension_forces


class FrontHelperSpring(Effect):
    """An extra linear spring k_h across the front suspension: force k_h * delta_front."""

    name = "front_helper_spring"
    parameters = {"k_h": EffectParameter(2e4, 0.0, 1e5, "N/m", "helper spring rate")}

    def force(self, ctx, t, q, qdot, u, udot, z=None):
        d = suspension_compression(ctx, q)
        F = np.concatenate([ctx.v["k_h"][..., None] * d[..., :1], 0.0 * d[..., 1:]], axis=-1)
        return suspension_forces(ctx, F)
'''


def test_user_effect_in_its_own_file_is_loaded_and_acts_as_its_physics_says(tmp_path):
    path = tmp_path / "my_effects.py"
    path.write_text(textwrap.dedent(USER_EFFECT))
    classes = load_effects_from_file(path)
    assert [c.name for c in classes] == ["front_helper_spring"]
    assert "front_helper_spring" in available_effects()
    k_h = 3e4
    eff = get_effect("front_helper_spring", k_h=k_h)
    # A parallel spring is the linear model with kfs + k_h: an independent answer.
    p = VehicleParams()
    got = simulate_effects(p, None, effects=[eff])
    want = simulate(p.replace(kfs=p.kfs + k_h))
    base = simulate(p)
    scale = np.max(np.abs(want.pitch))
    assert np.max(np.abs(got.pitch - want.pitch)) < 2e-3 * scale
    assert np.max(np.abs(base.pitch - want.pitch)) > 0.05 * scale  # the effect matters
    # Loading the same (edited) file again replaces the class instead of failing.
    path.write_text(textwrap.dedent(USER_EFFECT).replace("2e4, 0.0", "1e4, 0.0"))
    load_effects_from_file(path)
    assert effect_class("front_helper_spring").parameters["k_h"].default == 1e4


def test_effect_file_errors_are_clear(tmp_path):
    with pytest.raises(EffectError, match="does not exist"):
        load_effects_from_file(tmp_path / "missing.py")
    bad = tmp_path / "broken.py"
    bad.write_text("import numpy as np\ndef broken(:\n")
    with pytest.raises(EffectError, match="failed to import: SyntaxError"):
        load_effects_from_file(bad)
    empty = tmp_path / "empty.py"
    empty.write_text("x = 1\n")
    with pytest.raises(EffectError, match="defines no Effect subclass"):
        load_effects_from_file(empty)
    with pytest.raises(EffectError, match=".py file"):
        load_effects_from_file(tmp_path / "effects.txt")


def test_parameter_definition_is_checked():
    with pytest.raises(EffectError, match="outside its bounds"):
        EffectParameter(5.0, 0.0, 1.0, "m", "too big a default")


def test_the_walk_through_in_docs_runs(tmp_path, monkeypatch):
    import re
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "effects.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", doc, re.S)
    usage, user_file, loading = blocks[0], blocks[1], blocks[2]
    (tmp_path / "my_effects.py").write_text(user_file)
    monkeypatch.chdir(tmp_path)
    scope: dict = {}
    exec(compile(usage, "effects.md[usage]", "exec"), scope)
    exec(compile(loading, "effects.md[walk-through]", "exec"), scope)
    r = scope["r"]
    # The documented effect is a friction: it damps the ride compared with the linear model.
    assert r.effects[0].name == "leaf_friction"
    assert np.abs(r.pitch[0, r.t > 4.0]).max() < np.abs(simulate().pitch[0, r.t > 4.0]).max()
    with pytest.raises(EffectError, match=r"mu = 0.9 1 is outside its bounds \[0.0, 0.5\]"):
        get_effect("leaf_friction", mu=0.9)


def test_user_effect_file_named_in_a_scenario_is_fitted_back(tmp_path):
    # The whole user story: effect file + scenario -> synthetic phone drive with the effect
    # -> calibration of the effect's own parameter recovers it.
    from halfcar import ParabolicBump
    from halfcar.calibration.alignment import simulate_drive
    from halfcar.calibration.fit import calibrate
    from halfcar.calibration.measured_drive import drive_from_imu
    from halfcar.effects.loader import build_effects
    from halfcar.io.scenario import scenario_from_dict
    from halfcar.sim.imu import PHONE_NOISE

    # Its own name: another file's class already holds "front_helper_spring" in this process.
    (tmp_path / "helper.py").write_text(textwrap.dedent(USER_EFFECT).replace(
        '"front_helper_spring"', '"scenario_helper_spring"'))
    scenario = scenario_from_dict(
        {"vehicle": {}, "speed": 1.27, "road": {"type": "bump", "height": 0.04, "width": 0.4},
         "effects": [{"name": "scenario_helper_spring", "values": {"k_h": 4e4}}],
         "effect_files": ["helper.py"]}, source="drive.yaml", base_dir=tmp_path)
    truth = build_effects(scenario)
    assert truth[0].name == "scenario_helper_spring" and truth[0].values["k_h"] == 4e4
    imu = simulate_drive(VehicleParams(), ParabolicBump(), 1.27, truth, noise=PHONE_NOISE,
                         duration=5.0, t_bump=1.5, rate=10.0, seed=3)
    res = calibrate([drive_from_imu(imu, 1.27)], VehicleParams(), ParabolicBump(),
                    parameters=["scenario_helper_spring.k_h"],
                    effects=[truth[0].replace(k_h=1e4)],
                    nuisance=("t_bump",), max_evaluations=30, reweight=False)
    k_h, se = res.values[0], res.std_errors[0]
    assert abs(k_h - 4e4) < 3 * se and se < 0.1 * 4e4, (k_h, se)


def test_the_scenario_loader_sees_every_builtin_effect(tmp_path):
    from halfcar.effects.loader import build_effects
    from halfcar.io.scenario import scenario_from_dict

    scenario = scenario_from_dict(
        {"vehicle": {}, "speed": 1.27, "road": {"type": "bump", "height": 0.04, "width": 0.4},
         "effects": [{"name": n, "values": {}} for n in sorted(NINE)]},
        source="drive.yaml", base_dir=tmp_path)
    built = build_effects(scenario)
    assert [e.name for e in built] == sorted(NINE)
    assert all(type(e) is effect_class(e.name) for e in built)
