"""Replay a recorded drive (halfcar bag play) into the estimator (docs/ros.md).

    ros2 launch halfcar_estimator replay_estimate.launch.py bag:=bags/suv_bump_10kmh
    ros2 launch halfcar_estimator replay_estimate.launch.py bag:=my_drive rate:=2.0

The player waits for the estimator's subscription before the first message, so nothing is
lost at start-up; ``localhost:=true`` (the default) keeps every DDS socket on 127.0.0.1.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from halfcar_sim.dds import launch_actions as loopback_actions


def generate_launch_description():
    """The estimator, fed by ``halfcar bag play`` of the ``bag`` argument."""
    localhost = LaunchConfiguration("localhost")
    return LaunchDescription([
        DeclareLaunchArgument("bag", description="rosbag2 folder with a sensor_msgs/Imu topic"),
        DeclareLaunchArgument("rate", default_value="1.0", description="replay speed factor"),
        DeclareLaunchArgument("localhost", default_value="true",
                              description="keep every DDS socket on the loopback interface"),
        *loopback_actions(localhost),
        Node(package="halfcar_estimator", executable="estimator", name="estimator",
             output="screen",
             parameters=[PathJoinSubstitution([FindPackageShare("halfcar_estimator"), "config",
                                               "estimator.yaml"])]),
        ExecuteProcess(cmd=["halfcar", "bag", "play", LaunchConfiguration("bag"),
                            "--rate", LaunchConfiguration("rate"),
                            "--wait-for-subscribers", "1"], output="screen"),
    ])
