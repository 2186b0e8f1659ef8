"""Controllers: anything that picks an action from an observation, SB3 style.

A controller has ``predict(observation, state=None, episode_start=None,
deterministic=True) -> (action, state)``, the signature of SB3's
``BaseAlgorithm.predict``, so a loaded SB3 model, a live one, or a scripted
player below can drive any seat.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
from gymnasium import spaces


class Controller(Protocol):
    """What can drive a seat: SB3's ``predict`` signature."""

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """The action for one observation, or the actions for a batch (leading axis), and the recurrent state.

        :param observation: one observation of the seat's observation space, or a batch of them along a leading axis
        :param state: the recurrent state the previous call returned; None at the start or for a stateless controller
        :param episode_start: per observation, whether an episode starts with it (a recurrent state is reset
            there); None: none does
        :param deterministic: pick the greedy action rather than sampling one
        """
        ...


class ScriptedController:
    """Base for hand-written controllers: ``act(obs) -> action`` for one observation.

    ``predict`` accepts one observation or a batch (leading axis) like SB3.

    :param observation_space: the seat's observation space
    :param action_space: the seat's action space
    """

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space):
        self.observation_space = observation_space
        self.action_space = action_space

    def act(self, observation: np.ndarray) -> Any:
        """The action for one observation (the subclass's rule).

        :param observation: one observation, of ``observation_space``'s shape
        """
        raise NotImplementedError

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        """SB3's ``predict``: :meth:`act` on one observation, or on each row of a batch in order.

        :param observation: one observation, or a batch along a leading axis (any shape but the observation
            space's is taken as a batch)
        :param state: returned as given (scripted controllers keep no state)
        :param episode_start: ignored
        :param deterministic: ignored: the controller's rule decides (a :class:`RandomController` still draws)
        """
        obs = np.asarray(observation)
        if obs.shape == self.observation_space.shape:
            return np.asarray(self.act(obs)), state
        return np.stack([np.asarray(self.act(o)) for o in obs]), state


class NoopController(ScriptedController):
    """Always the "do nothing" action.

    :param observation_space: the seat's observation space
    :param action_space: the seat's action space
    :param action: the game's own "do nothing" action (e.g. racing's ``NOOP_ACTION``: no gas is not the zero vector
        there), which must lie in ``action_space``; None: ``start`` for ``Discrete`` and zeros (clipped into the
        box) for ``Box``, TypeError for other spaces
    """

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space, action: Any = None):
        super().__init__(observation_space, action_space)
        if action is None:
            if isinstance(action_space, spaces.Discrete):
                action = action_space.start
            elif isinstance(action_space, spaces.Box):
                action = np.clip(np.zeros(action_space.shape, action_space.dtype), action_space.low, action_space.high)
            else:
                raise TypeError(f"no default noop action for {action_space}: pass action=")
        elif isinstance(action_space, spaces.Box):
            action = np.asarray(action, dtype=action_space.dtype)
        if not action_space.contains(action):
            raise ValueError(f"noop action {action!r} is not in the action space {action_space}")
        self.action = action

    def act(self, observation):
        """The noop action (a copy, so a caller may write into it).

        :param observation: ignored
        """
        return self.action.copy() if isinstance(self.action, np.ndarray) else self.action  # callers may write into it


class RandomController(ScriptedController):
    """Uniform random actions drawn from an explicit, seeded generator.

    :param observation_space: the seat's observation space
    :param action_space: the seat's action space, ``Discrete`` or ``Box`` (:meth:`act` raises TypeError for others)
    :param rng: the generator every action is drawn from; it is used, not copied, so other draws from it change the
        actions
    """

    def __init__(self, observation_space, action_space, rng: np.random.Generator):
        super().__init__(observation_space, action_space)
        self.rng = rng

    def act(self, observation):
        """A uniform random action from the controller's generator.

        :param observation: ignored
        """
        space = self.action_space
        if isinstance(space, spaces.Discrete):
            return space.start + int(self.rng.integers(space.n))
        if isinstance(space, spaces.Box):
            return self.rng.uniform(space.low, space.high).astype(space.dtype)
        raise TypeError(f"random actions need a Discrete or Box action space, not {space}")
