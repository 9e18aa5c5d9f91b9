"""The model-improvement loop: one experiment (drives, car, road, phone) and the lab loop
compare -> diagnose -> add the missing effect -> refit.
"""
