"""The ``ftclab`` command line: a thin Typer layer over the library, one module per command family.

May import every layer; no library module imports it.
"""

from ftclab.cli.root import app, main

__all__ = ["app", "main"]
