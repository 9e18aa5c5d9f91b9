"""Analysis of model vs measurement: the comparison report, road events in a long drive, the
diagnosis of a missing physical effect, sparse regression of the residual, the online monitor.
"""
