"""symform: distributed attitude control of quadrotor formations, built symbolically once."""
__version__ = "0.1.0"
