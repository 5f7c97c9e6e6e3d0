"""The version of ilc-pin."""

__version__ = "0.1.0"
