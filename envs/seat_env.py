"""One seat of a PettingZoo ``ParallelEnv`` as a single-agent Gymnasium env.

The seat's spaces are its own (heterogeneous seats need no padding); every
other live seat is driven by a controller: anything with SB3's
``predict(obs, deterministic=...)``, e.g. a loaded ``PPO`` or a scripted
player from ``envs.controllers``. So plain ``PPO("MlpPolicy", SeatEnv(...))``
trains one seat against fixed opponents.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import gymnasium as gym
from gymnasium.envs.registration import EnvSpec
from pettingzoo import ParallelEnv

from envs.controllers import Controller


class SeatEnv(gym.Env):
    """``seat`` of ``make_env(render_mode=...)``; ``controllers`` maps each other seat to its driver.

    Episodes end for the seat when it terminates or truncates.

    :param make_env: ``make_env(render_mode=...)`` -> the game's ``ParallelEnv``, e.g. ``multilander_v0.parallel_env``
        (Gymnasium's checker calls it again through the env's spec)
    :param seat: the seat this env plays, one of the game's ``possible_agents``
    :param controllers: seat -> driver for every other seat (SB3's ``predict``: a loaded model or a scripted player);
        ValueError if one is missing
    :param deterministic: passed to the controllers' ``predict``: greedy actions rather than sampled ones
    :param render_mode: the game's render mode: None, ``"rgb_array"`` or ``"human"``
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 30}  # the instance's come from its game

    def __init__(
        self,
        make_env: Callable[..., ParallelEnv],
        seat: str,
        controllers: Mapping[str, Controller],
        deterministic: bool = True,
        render_mode: str | None = None,
    ):
        self.game = make_env(render_mode=render_mode)
        if seat not in self.game.possible_agents:
            raise ValueError(f"unknown seat {seat!r}; valid: {self.game.possible_agents}")
        missing = set(self.game.possible_agents) - {seat} - set(controllers)
        if missing:
            raise ValueError(f"no controller for seat(s) {sorted(missing)}")
        self.seat = seat
        self.controllers = controllers
        self.deterministic = deterministic
        self.observation_space = self.game.observation_space(seat)
        self.action_space = self.game.action_space(seat)
        self.render_mode = render_mode
        self.metadata = {
            "render_modes": list(self.game.metadata.get("render_modes", [])),
            "render_fps": self.game.metadata.get("render_fps", 30),
        }
        # A spec lets Gymnasium's checker rebuild the env in each render mode.
        self.spec = EnvSpec(
            id="selfplay/Seat-v0",
            entry_point=SeatEnv,  # type: ignore[arg-type]  # gymnasium's EnvCreator protocol is (**kwargs) only
            kwargs={"make_env": make_env, "seat": seat, "controllers": controllers, "deterministic": deterministic},
        )
        self._obs: dict[str, Any] = {}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Gymnasium's ``reset``: a new episode of the game; the seat's first observation and info.

        :param seed: seeds this env's generator and the game; None: the game's seed is drawn from this env's
            generator, so episodes differ but a seeded sequence of them replays
        :param options: passed to the game's ``reset`` (racing: ``{"grid": [slot per car]}``)
        """
        super().reset(seed=seed)
        if seed is None:  # draw the game's seed from our own generator so episodes differ but replay
            seed = int(self.np_random.integers(2**31))
        self._obs, infos = self.game.reset(seed=seed, options=options)
        return self._obs[self.seat], infos.get(self.seat, {})

    def step(self, action):
        """Gymnasium's ``step``: the seat's action, every other seat's from its controller; the seat's observation,
        reward, termination, truncation and info.

        :param action: the seat's action, in its action space
        """
        actions = {
            agent: self.controllers[agent].predict(self._obs[agent], deterministic=self.deterministic)[0]
            for agent in self.game.agents
            if agent != self.seat
        }
        actions[self.seat] = action
        self._obs, rewards, terminations, truncations, infos = self.game.step(actions)
        return (
            self._obs[self.seat],
            float(rewards[self.seat]),
            bool(terminations[self.seat]),
            bool(truncations[self.seat]),
            infos.get(self.seat, {}),
        )

    def render(self):
        """The game's frame."""
        return self.game.render()

    def close(self):
        """Close the game."""
        self.game.close()
