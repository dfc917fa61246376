"""enclose: robust near-optimal target enclosing guidance as a MAVLink companion."""

__version__ = "0.1.0"
