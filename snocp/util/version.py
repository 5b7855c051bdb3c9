"""snocp's version (the package metadata reads it from here)."""

__version__ = "0.18.0"
