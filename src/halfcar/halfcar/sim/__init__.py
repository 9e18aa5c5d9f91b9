"""Simulation: the exact linear solver, the simulator with physical effects, what an IMU and its
signal chain report, ground truth, and simulated phone drives from a recipe.
"""
