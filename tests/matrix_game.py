"""A one-step matrix game registered as a game for the tests: rock-paper-scissors, optionally with a fourth move.

Its exact answers are known, which the learned and estimated ones are checked against: against "always rock"
the best response (paper) wins every game, an exploitability of 0.5; the uniform policy over rock, paper and
scissors cannot be beaten in expectation, an exploitability of 0. With ``well=True`` the game is
rock-paper-scissors-well (the well swallows rock and scissors, paper covers the well): rock is dominated (the well
beats everything rock beats, and beats rock), and the Nash equilibrium is uniform over paper, scissors and well.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from envs.controllers import NoopController, RandomController, ScriptedController
from envs.registry import _ENTRIES, EnvEntry, register

ROCK, PAPER, SCISSORS, WELL = range(4)
MOVES = ("rock", "paper", "scissors", "well")
BEATS = {PAPER: {ROCK, WELL}, SCISSORS: {PAPER}, ROCK: {SCISSORS}, WELL: {ROCK, SCISSORS}}
"""Move -> the moves it beats."""


class MatrixGameEnv(ParallelEnv):
    """Two players each pick a move once; the winner gets +1 and the loser -1, equal moves 0 each."""

    metadata = {"name": "rps_v0", "render_fps": 1}

    def __init__(self, render_mode=None, well: bool = False):
        self.possible_agents = ["p0", "p1"]
        self.moves = 4 if well else 3
        self._obs = spaces.Box(0.0, 1.0, (1,), np.float32)
        self._act = spaces.Discrete(self.moves)
        self.render_mode = render_mode

    def observation_space(self, agent):
        return self._obs

    def action_space(self, agent):
        return self._act

    def reset(self, seed=None, options=None):
        self.agents = list(self.possible_agents)
        return {a: np.zeros(1, np.float32) for a in self.agents}, {a: {} for a in self.agents}

    def step(self, actions):
        a, b = int(actions["p0"]), int(actions["p1"])
        lead = (b in BEATS[a]) - (a in BEATS[b])
        agents, self.agents = self.agents, []
        observations = {x: np.zeros(1, np.float32) for x in agents}
        return (
            observations,
            {"p0": float(lead), "p1": float(-lead)},
            dict.fromkeys(agents, True),
            dict.fromkeys(agents, False),
            {x: {} for x in agents},
        )


class Always(ScriptedController):
    """Plays one move every time."""

    def __init__(self, observation_space, action_space, move: int):
        super().__init__(observation_space, action_space)
        self.move = move

    def act(self, observation):
        return self.move


class Mixed(ScriptedController):
    """Draws each move from ``moves`` uniformly (from the seeded generator the game hands it)."""

    def __init__(self, observation_space, action_space, moves: tuple[int, ...], rng: np.random.Generator):
        super().__init__(observation_space, action_space)
        self.moves, self.rng = moves, rng

    def act(self, observation):
        return self.moves[int(self.rng.integers(len(self.moves)))]


def _always(move: int):
    return lambda agent, obs_space, act_space, rng: Always(obs_space, act_space, move)


def entry() -> EnvEntry:
    """The game's registry entry: a scripted player for every pure move, ``uniform`` over rock, paper and
    scissors (the Nash equilibrium without the well), and the registry's usual noop, random and heuristic
    (here: always paper)."""
    scripted = {name: _always(move) for move, name in enumerate(MOVES)}
    scripted |= {
        "uniform": lambda agent, o, s, rng: Mixed(o, s, (ROCK, PAPER, SCISSORS), rng),
        "heuristic": _always(PAPER),
        "noop": lambda agent, o, s, rng: NoopController(o, s),
        "random": lambda agent, o, s, rng: RandomController(o, s, rng),
    }
    return EnvEntry(
        name="rps",
        env_id="rps_v0",
        make=lambda render_mode=None, **options: MatrixGameEnv(render_mode, **options),
        role=lambda seat: "player",
        scripted=scripted,
    )


def registered():
    """Register the game as ``rps`` for the caller's test (a fixture's body: ``yield from registered()``)."""
    register("rps", entry)
    try:
        yield entry()
    finally:
        del _ENTRIES["rps"]
