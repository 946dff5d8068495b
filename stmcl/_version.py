"""stmcl's version: a leaf, so that the stages read it without importing the package's face (which imports them)."""

__version__ = "0.1.0"
