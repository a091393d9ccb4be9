"""ftclab's version (kept in step with pyproject.toml; a test checks it)."""

__version__ = "0.1.0"
