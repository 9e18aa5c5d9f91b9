"""The nodes' shared parameter helpers, without ROS: descriptors and unknown names."""

import pytest

from halfcar.common.node_parameters import (
    ConfigError,
    Spec,
    descriptor_fields,
    reject_unknown,
    unknown_parameters,
)


def test_a_descriptor_carries_the_unit_the_rule_and_read_only():
    spec = Spec("qos.reliability", "reliable", str, "", "input QoS", read_only=True,
                choices=("reliable", "best_effort"))
    assert descriptor_fields(spec) == {"description": "input QoS", "read_only": True,
                                       "additional_constraints": "one of: reliable, best_effort"}
    speed = Spec("speed", 1.0, float, "m/s", "forward speed")
    assert descriptor_fields(speed)["description"] == "forward speed [m/s]"
    assert descriptor_fields(speed)["additional_constraints"] == ""


def test_unknown_names_are_refused_but_rclpys_own_are_not():
    known = ["speed", "imu.rate"]
    given = {"imu.rat": 1, "use_sim_time": True, "qos_overrides./imu.reliability": "x",
             "speed": 2.0}
    assert unknown_parameters(given, known) == ["imu.rat"]
    with pytest.raises(ConfigError, match=r"unknown parameter\(s\) \['imu.rat'\]; known: "
                                          r"speed, imu.rate"):
        reject_unknown(given, known)
    reject_unknown({"speed": 1.0, "use_sim_time": False}, known)  # nothing unknown: no error
