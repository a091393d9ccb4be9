"""Views of stored runs: comparisons (tables, plots) and Rerun replays.

May import the run store and the simulation core; never studies or the command line.
"""
