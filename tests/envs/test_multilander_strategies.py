"""The scripted lander team strategies play the game differently (envs/multilander/strategies.py)."""

import numpy as np
import pytest

from envs.multilander import multilander as ml
from envs.registry import get_env
from tests.envs.strategy_features import leave_one_out_accuracy

STRATEGIES = ("heuristic", "rammer", "sniper", "camper")
SEEDS = range(8)


def episode(strategy: str, seed: int, opponent: str = "heuristic") -> dict[str, float]:
    """Red plays ``strategy`` against ``opponent``: how its attacker acted and where its landers went."""
    entry = get_env("lander")
    env = entry.make()
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    drivers = {
        seat: entry.scripted[strategy if seat.startswith("red") else opponent](
            seat, env.observation_space(seat), env.action_space(seat), rng
        )
        for seat in env.possible_agents
    }
    actions, distance, altitude, net = [], [], [], 0.0
    while env.agents:
        act = {seat: int(np.asarray(drivers[seat].predict(obs[seat])[0])) for seat in env.agents}
        actions.append(act["red_attacker"])
        obs, rewards, *_ = env.step(act)
        net += rewards["red_descender"]
        s = env.unwrapped.lander_states  # world frame, red on the left: red's canonical frame
        distance.append(np.hypot((s[1, 0] - s[2, 0]) * ml.X_SCALE, (s[1, 1] - s[2, 1]) * ml.Y_SCALE))
        altitude.append(s[1, 1] * ml.Y_SCALE)
    half = len(distance) // 2
    s = env.unwrapped.lander_states
    return {
        "fire": float(np.mean(np.equal(actions, ml.FIRE))),
        "main": float(np.mean(np.equal(actions, ml.MAIN))),
        "distance": float(np.mean(distance[half:])),
        "closest": float(np.min(distance)),
        "altitude": float(np.mean(altitude[half:])),
        "attacker_x": float(s[1, 0] * ml.X_SCALE),
        "descender_x": float(s[0, 0] * ml.X_SCALE),
        "net": net,
    }


@pytest.fixture(scope="module")
def played() -> dict[str, list[dict[str, float]]]:
    return {name: [episode(name, seed) for seed in SEEDS] for name in STRATEGIES}


def test_every_strategy_is_recognised_from_how_it_plays(played):
    features = {name: np.array([[v for k, v in e.items() if k != "net"] for e in eps]) for name, eps in played.items()}
    accuracy, per_strategy = leave_one_out_accuracy(features)
    assert accuracy >= 0.8 and min(per_strategy.values()) >= 0.5, per_strategy  # chance: 0.25


def test_each_strategy_has_its_signature(played):
    mean = {name: {k: np.mean([e[k] for e in eps]) for k in eps[0]} for name, eps in played.items()}
    assert mean["rammer"]["fire"] == 0 and mean["camper"]["fire"] == 0  # they never shoot
    assert mean["sniper"]["fire"] > 0
    assert mean["rammer"]["closest"] < mean["heuristic"]["closest"] < mean["sniper"]["closest"]  # rams, stands off
    assert mean["camper"]["altitude"] < min(mean[n]["altitude"] for n in ("heuristic", "rammer", "sniper"))
    on_pad = np.mean([abs(e["attacker_x"]) < ml.HELIPAD_HALF_W for e in played["camper"]])
    assert on_pad >= 0.75  # the camper's attacker ends on the pad


@pytest.mark.parametrize("strategy", ["rammer", "sniper", "camper"])
@pytest.mark.parametrize("opponent", ["noop", "random"])
def test_every_strategy_beats_noop_and_random(strategy, opponent):
    wins = sum(episode(strategy, seed, opponent)["net"] > ml.DRAW_BAND for seed in range(4))
    assert wins >= 3
