"""Vehicle parameters: Table 3 defaults, validation with named errors, batches."""

import math

import numpy as np
import pytest

from halfcar import VehicleParams
from halfcar.vehicle.params import PARAM_NAMES, ParameterError


def test_table3_defaults():
    p = VehicleParams()
    table3 = {"m1": 100, "m2": 100, "m3": 1749, "I3": 5000, "kfs": 1e5, "krs": 2e5,
              "kft": 1e6, "krt": 1e6, "bf": 5000, "br": 5000, "lf": 1.4235, "lr": 1.4235}
    assert set(PARAM_NAMES) == set(table3)
    for k, v in table3.items():
        assert getattr(p, k) == v, k
    assert p.m3 == 1949 - 2 * 100  # Section 3.3: sprung = vehicle - unsprung
    assert math.isclose(float(p.wheelbase), 2.847)
    assert p.batch_size is None


NON_POSITIVE = ["m1", "m2", "m3", "I3", "kfs", "krs", "kft", "krt", "lf", "lr"]


@pytest.mark.parametrize("name", NON_POSITIVE)
@pytest.mark.parametrize("value", [0.0, -1.0])
def test_non_positive_rejected_naming_field_and_value(name, value):
    with pytest.raises(ParameterError, match=rf"{name}\b.*> 0.*got {value!r}"):
        VehicleParams(**{name: value})


@pytest.mark.parametrize("name", ["bf", "br"])
def test_negative_damping_rejected_zero_allowed(name):
    with pytest.raises(ParameterError, match=rf"{name}\b.*>= 0.*got -10.0"):
        VehicleParams(**{name: -10.0})
    assert getattr(VehicleParams(**{name: 0.0}), name) == 0.0


@pytest.mark.parametrize("name", PARAM_NAMES)
@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_non_finite_rejected(name, value):
    with pytest.raises(ParameterError, match=rf"{name}\b.*got {value!r}"):
        VehicleParams(**{name: value})


@pytest.mark.parametrize("value", ["heavy", None, True])
def test_non_numbers_rejected(value):
    with pytest.raises(ParameterError, match=rf"m3\b.*got {value!r}"):
        VehicleParams(m3=value)


def test_bad_element_of_a_batch_is_named():
    with pytest.raises(ParameterError, match=r"kfs\b.*got -5.0"):
        VehicleParams(kfs=np.array([1e5, -5.0, 2e5]))
    with pytest.raises(ParameterError, match="equal lengths"):
        VehicleParams(kfs=np.ones(3), krs=np.ones(2))
    with pytest.raises(ParameterError, match="1-D"):
        VehicleParams(kfs=np.ones((2, 2)))


def test_unknown_keys_rejected_by_name():
    with pytest.raises(ParameterError, match="kfz"):
        VehicleParams.from_dict({"kfz": 1e5})
    with pytest.raises(ParameterError, match="wheelbase"):
        VehicleParams().replace(wheelbase=3.0)
    with pytest.raises(ParameterError, match=r"my.yaml.*m1.*'100'"):
        VehicleParams.from_dict({"m1": "100"}, source="my.yaml")
    with pytest.raises(ParameterError, match=r"m1.*> 0"):
        VehicleParams().replace(m1=-1)


def test_dict_round_trip_and_batches():
    p = VehicleParams(kfs=np.array([8e4, 1e5, 1.2e5]))
    assert p.batch_size == 3
    again = VehicleParams.from_dict(p.to_dict())
    for k in PARAM_NAMES:
        np.testing.assert_array_equal(np.asarray(getattr(again, k)), np.asarray(getattr(p, k)))
    singles = [p.unbatch(i) for i in range(3)]
    assert [s.kfs for s in singles] == [8e4, 1e5, 1.2e5]
    stacked = VehicleParams.stack(singles)
    np.testing.assert_array_equal(stacked.arrays()["kfs"], p.arrays()["kfs"])
    np.testing.assert_array_equal(stacked.arrays()["m3"], [1749.0] * 3)
    assert p.arrays()["m1"].shape == (3,)
