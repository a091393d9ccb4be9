"""The simulation core: scenario schema and registry, plants, control laws, expressions, the kernel, metrics.

Arrays in, arrays out: no run store, no files written, no terminal. Imports only ``ftclab.errors``
(and the scenario file it is given).
"""
