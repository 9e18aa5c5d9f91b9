"""ROS 2 optimiser node: runs the DOE and response-surface optimisation as a service and publishes recommended coefficients."""
