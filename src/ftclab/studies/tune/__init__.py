"""Gain tuning (``ftclab tune``): an Optuna study over scenario keys, its trials evaluated like runs.

``spec`` reads and validates a tuning file (nothing runs before it passes), ``space`` turns its
``[space]`` into Optuna distributions and scenario overrides, ``objective`` evaluates one trial's
parameters over the cases, ``study`` drives the Optuna study (storage, samplers, ask/tell in
batches on worker processes), ``outputs`` writes trials.csv, best.toml / pareto/, report.md.
The file format and the outputs are described in docs/tune.md.
"""
