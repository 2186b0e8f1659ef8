"""selfplay: competitive multi-agent RL on Stable-Baselines3."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("selfplay")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0.0.0+unknown"
