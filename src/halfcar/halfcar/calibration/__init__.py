"""Calibration: a measured drive, the model aligned to it, the least-squares problem, the fit
(with an unknown road shape), the measured speed profile and the coloured noise model.
"""
