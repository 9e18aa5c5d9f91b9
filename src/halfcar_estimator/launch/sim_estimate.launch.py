"""Simulator -> estimator -> residual monitor on this machine (docs/ros.md).

    ros2 launch halfcar_estimator sim_estimate.launch.py
    ros2 launch halfcar_estimator sim_estimate.launch.py rate_factor:=4.0 localhost:=false

Each node reads its parameter file (``share/<package>/config/<node>.yaml``, ``/**`` keys);
``localhost:=true`` (the default) keeps every DDS socket on 127.0.0.1 (config/fastdds_localhost.xml
of halfcar_sim).
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from halfcar_sim.dds import launch_actions as loopback_actions


def _config(package, name):
    return PathJoinSubstitution([FindPackageShare(package), "config", name])


def generate_launch_description():
    """The simulator, the estimator and the residual monitor, on the loopback interface."""
    localhost = LaunchConfiguration("localhost")
    rate_factor = LaunchConfiguration("rate_factor")
    return LaunchDescription([
        DeclareLaunchArgument("localhost", default_value="true",
                              description="keep every DDS socket on the loopback interface"),
        DeclareLaunchArgument("rate_factor", default_value="1.0",
                              description="simulation speed: 1 = real time, 0 = flat out"),
        *loopback_actions(localhost),
        Node(package="halfcar_sim", executable="simulator", name="simulator", output="screen",
             parameters=[_config("halfcar_sim", "simulator.yaml"),
                         {"repeat": True, "exit_when_done": False,
                          "rate_factor": rate_factor}]),
        Node(package="halfcar_estimator", executable="estimator", name="estimator",
             output="screen", parameters=[_config("halfcar_estimator", "estimator.yaml")]),
        Node(package="halfcar_estimator", executable="residual_monitor", name="residual_monitor",
             output="screen",
             parameters=[_config("halfcar_estimator", "residual_monitor.yaml")]),
    ])
