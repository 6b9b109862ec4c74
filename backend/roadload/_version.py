"""The package's version, in a module of its own so private modules need not import the package."""

__version__ = "0.1.0"
