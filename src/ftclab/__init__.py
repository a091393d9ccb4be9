"""ftclab: a lab for fault-tolerant sliding-mode control of robot manipulators."""

from ftclab.version import __version__
