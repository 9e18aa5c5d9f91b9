"""ROS 2 estimator node: fuses an IMU stream into body pitch and vertical acceleration."""
