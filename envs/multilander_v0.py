"""PettingZoo-style versioned entry point of the multi-lander game.

>>> from envs import multilander_v0
>>> env = multilander_v0.parallel_env(render_mode="rgb_array", reward="net")
"""

from pettingzoo.utils.conversions import parallel_to_aec

from envs.multilander.multilander import MultiLanderEnv

raw_env = MultiLanderEnv
ENV_VERSION = 0


def parallel_env(render_mode: str | None = None, **options) -> MultiLanderEnv:
    """The ``ParallelEnv``; ``options`` as documented on :class:`MultiLanderEnv`.

    :param render_mode: None, ``"rgb_array"`` (600x400 frames) or ``"human"``
    :param options: ``reward``, ``reward_shape``, ``frame_skip``, ``max_cycles``, ``out_of_bounds_cost``,
        ``view_radius``
    """
    return MultiLanderEnv(render_mode=render_mode, **options)


def env(render_mode: str | None = None, **options):
    """The same game through PettingZoo's AEC interface.

    :param render_mode: as for :func:`parallel_env`
    :param options: as for :func:`parallel_env`
    """
    return parallel_to_aec(parallel_env(render_mode=render_mode, **options))
