"""ROS 2 simulator node: publishes sensor_msgs/Imu and ground truth for the half-car model driving over a road."""
