"""The vehicle: Table 3 parameters, the second-order system they define, its static sag, the
linear state space and its modes and settle time.
"""
