"""Studies made of many runs: sweeps and Monte Carlo campaigns, and the paper's reproduction.

Imports views, the run store and the simulation core; never the command line.
"""
