import pytest

TINY = [
    "--set", "ppo.n_steps=32",
    "--set", "ppo.batch_size=32",
    "--set", "ppo.n_epochs=1",
    "--set", "ppo.net_arch=16",
    "--no-progress",
]
"""Tiny PPO settings so a whole run takes a second or two."""


@pytest.fixture
def tiny():
    return list(TINY)
