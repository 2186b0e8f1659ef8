"""Scripted lander games the env tests play: a descender alone, and team matches."""

from __future__ import annotations

import numpy as np

from envs import multilander_v0
from envs.controllers import NoopController, RandomController
from envs.multilander import multilander as ml
from envs.multilander.heuristic import HeuristicAttacker, HeuristicDescender, fly_to, physical


class HoverAtSpawn:
    """Holds the descender where it spawned (the seed-004 reward's favourite, see MultiLanderEnv)."""

    def __init__(self):
        self.target = None

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        own = observation[: ml.BLOCK]
        if self.target is None:
            self.target = physical(own)[:2]
        return np.asarray(fly_to(own, self.target, hover=False)), state


def descender_controller(kind: str, env, seed: int = 0):
    spaces = env.observation_space("red_descender"), env.action_space("red_descender")
    return {
        "pad": lambda: HeuristicDescender(*spaces),
        "hover": HoverAtSpawn,
        "noop": lambda: NoopController(*spaces),
        "random": lambda: RandomController(*spaces, np.random.default_rng(seed)),
    }[kind]()


def descender_alone(kind: str, seat: str, seeds, **options) -> tuple[np.ndarray, np.ndarray]:
    """``seat``'s own return and whether it ended with both legs on the pad, per seed; every other lander noops."""
    env = multilander_v0.parallel_env(reward="own", **options)
    returns, landed = [], []
    for seed in seeds:
        controller = descender_controller(kind, env, seed)
        obs, _ = env.reset(seed=seed)
        total = 0.0
        while env.agents:
            actions = dict.fromkeys(ml.AGENTS, 0)
            actions[seat] = int(controller.predict(obs[seat])[0])
            obs, rewards, *_ = env.step(actions)
            total += rewards[seat]
        x, *_, left, right = env.lander_states[ml.AGENTS.index(seat)]
        returns.append(total)
        landed.append(bool(left and right and abs(x) * ml.X_SCALE < ml.HELIPAD_HALF_W))
    return np.array(returns), np.array(landed)


def team(kind: str, env, side: str, rng) -> dict:
    """The drivers of ``side``'s two seats: heuristic, noop or random."""
    drivers = {}
    for role, scripted in (("descender", HeuristicDescender), ("attacker", HeuristicAttacker)):
        seat = f"{side}_{role}"
        spaces = env.observation_space(seat), env.action_space(seat)
        if kind == "random":
            drivers[seat] = RandomController(*spaces, rng)
        else:
            drivers[seat] = {"heuristic": scripted, "noop": NoopController}[kind](*spaces)
    return drivers


def team_game(red: str, blue: str, seed: int, reward: str = "net", **options) -> dict[str, float]:
    """One game of two scripted teams; every agent's summed reward."""
    env = multilander_v0.parallel_env(reward=reward, **options)
    rng = np.random.default_rng(seed)
    drivers = team(red, env, "red", rng) | team(blue, env, "blue", rng)
    obs, _ = env.reset(seed=seed)
    totals = dict.fromkeys(ml.AGENTS, 0.0)
    while env.agents:
        obs, rewards, *_ = env.step({a: int(drivers[a].predict(obs[a])[0]) for a in ml.AGENTS})
        for a in ml.AGENTS:
            totals[a] += rewards[a]
    return totals
