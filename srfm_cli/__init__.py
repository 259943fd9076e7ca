"""srfm: batch studies of post-impact control of a flexible-arm space robot."""

__version__ = "0.1.0"
