"""PettingZoo-style versioned entry point of the multi-car racing game.

>>> from envs import multiracing_v0
>>> env = multiracing_v0.parallel_env(num_cars=2, obs_type="vector")
"""

from pettingzoo.utils.conversions import parallel_to_aec

from envs.multiracing.multiracing import MultiRacingEnv

raw_env = MultiRacingEnv
ENV_VERSION = 0


def parallel_env(
    num_cars: int = 2, obs_type: str = "vector", render_mode: str | None = None, **options
) -> MultiRacingEnv:
    """The ``ParallelEnv``; arguments as documented on :class:`MultiRacingEnv`.

    :param num_cars: cars in the race, 1 to 4
    :param obs_type: ``"vector"`` or ``"pixels"`` (64x64 RGB)
    :param render_mode: None, ``"rgb_array"`` or ``"human"``
    :param options: ``max_cycles``, ``obs_cars``
    """
    return MultiRacingEnv(num_cars=num_cars, obs_type=obs_type, render_mode=render_mode, **options)


def env(num_cars: int = 2, obs_type: str = "vector", render_mode: str | None = None, **options):
    """The same game through PettingZoo's AEC interface.

    :param num_cars: as for :func:`parallel_env`
    :param obs_type: as for :func:`parallel_env`
    :param render_mode: as for :func:`parallel_env`
    :param options: as for :func:`parallel_env`
    """
    return parallel_to_aec(parallel_env(num_cars=num_cars, obs_type=obs_type, render_mode=render_mode, **options))
