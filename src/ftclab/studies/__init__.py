"""Studies made of many runs: sweeps and Monte Carlo campaigns, and the paper's reproduction.

May import views, the run store and the simulation core; never the command line.
"""
