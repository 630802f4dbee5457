"""The package version, in one place (``fireevac.__version__``, ``fireevac --version``, run records)."""

__version__ = "0.1.0"
