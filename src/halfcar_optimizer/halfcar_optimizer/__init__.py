"""ROS 2 optimiser node: DOE and response-surface optimisation as a service."""
