"""The competitive N-car racing game (seed 002); import it through ``envs.multiracing_v0``."""
