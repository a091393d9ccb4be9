"""The reproduction of Li, Yang, Chen, Lai (2022): its runs, its claims checked with numbers, its report.

How ftclab reads the paper is recorded in ``docs/paper.md``. Importing this package costs nothing
(the command line imports the defaults below at start-up); the modules import what they need.
"""

#: Where ``ftclab reproduce`` writes the figures, report.md and summary.json.
DEFAULT_OUT = "reports/paper"
#: Where it finds the paper's scenarios (normal.toml, fault.toml, tloe.toml).
DEFAULT_SCENARIOS = "scenarios"
