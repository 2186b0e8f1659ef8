"""The competitive 2v2 multi-lander game (seed 004); import it through ``envs.multilander_v0``."""
