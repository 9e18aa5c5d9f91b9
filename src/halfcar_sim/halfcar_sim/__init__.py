"""ROS 2 simulator node for the half-car model: publishes sensor_msgs/Imu and truth."""
