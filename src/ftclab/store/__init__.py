"""Runs on disk: the run store, the MCAP signal log, provenance, and executing a run into the store.

May import the simulation core and ``ftclab.errors``; nothing above (views, studies, command line).
"""
