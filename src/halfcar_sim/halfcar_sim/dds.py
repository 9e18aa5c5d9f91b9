"""DDS on loopback only: the Fast DDS profile and the environment that selects it.

``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` keeps traffic on the machine but lets Fast DDS bind
its sockets to 0.0.0.0 (listening on every interface). :func:`loopback_environment` selects
``config/fastdds_localhost.xml`` instead: shared memory between processes, UDP only on
127.0.0.1, discovery by unicast to the loopback peers.
"""

from __future__ import annotations

import os
from pathlib import Path

PROFILE_NAME = "fastdds_localhost.xml"


def profile_path() -> Path:
    """The installed profile (share/halfcar_sim/config), else the source tree's."""
    try:
        from ament_index_python.packages import get_package_share_directory

        p = Path(get_package_share_directory("halfcar_sim")) / "config" / PROFILE_NAME
        if p.is_file():
            return p
    except Exception:  # not installed with colcon (a pip -e checkout): use the source tree
        pass
    return Path(__file__).resolve().parents[1] / "config" / PROFILE_NAME


def loopback_environment(env=None) -> dict[str, str]:
    """``env`` (default os.environ) with the loopback profile selected.

    Only when the project asks for LOCALHOST (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) and
    the user has not chosen a profile of their own; otherwise ``env`` unchanged (copied).
    """
    out = dict(os.environ if env is None else env)
    if out.get("ROS_AUTOMATIC_DISCOVERY_RANGE") != "LOCALHOST":
        return out
    chosen = out.get("FASTRTPS_DEFAULT_PROFILES_FILE") or out.get("FASTDDS_DEFAULT_PROFILES_FILE")
    if chosen:
        if Path(chosen).name == PROFILE_NAME:
            # ours with LOCALHOST: the rmw would add sockets on 0.0.0.0 and on the external
            # interface on top of it (docs/ros.md); it keeps to loopback with SYSTEM_DEFAULT
            out["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SYSTEM_DEFAULT"
        return out
    p = str(profile_path())
    out["FASTRTPS_DEFAULT_PROFILES_FILE"] = p  # the name Fast DDS 2.x reads
    out["FASTDDS_DEFAULT_PROFILES_FILE"] = p  # and 3.x
    out["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SYSTEM_DEFAULT"  # the profile is stricter
    return out


def launch_actions(localhost):
    """Launch actions selecting the loopback profile when ``localhost`` (a launch substitution
    or text) is true: the launch files' equivalent of :func:`loopback_environment`."""
    from launch.actions import SetEnvironmentVariable
    from launch.conditions import IfCondition
    from launch.substitutions import PathJoinSubstitution
    from launch_ros.substitutions import FindPackageShare

    on = IfCondition(localhost)
    profile = PathJoinSubstitution([FindPackageShare("halfcar_sim"), "config", PROFILE_NAME])
    return [SetEnvironmentVariable("FASTRTPS_DEFAULT_PROFILES_FILE", profile, condition=on),
            SetEnvironmentVariable("FASTDDS_DEFAULT_PROFILES_FILE", profile, condition=on),
            SetEnvironmentVariable("ROS_AUTOMATIC_DISCOVERY_RANGE", "SYSTEM_DEFAULT",
                                   condition=on)]
