"""The engine's Learner must do exactly what SB3's own PPO.learn does on the same data."""

import json

import numpy as np
import pytest
import torch
from stable_baselines3.common.logger import configure
from stable_baselines3.common.utils import set_random_seed
from stable_baselines3.common.vec_env import DummyVecEnv

from envs import multilander_v0
from envs.controllers import NoopController
from envs.registry import get_env
from envs.seat_env import SeatEnv
from selfplay.config import PPOConfig, TrainConfig
from selfplay.engine import Engine, RewardScaler
from selfplay.paradigms import (
    Paradigm,
    Phase,
    PolicyDriver,
    ScriptedDriver,
    Slot,
    SnapshotDriver,
    build_paradigm,
    parse_driver,
    seat_alone,
)
from selfplay.policies import make_model, snapshot

SEAT = "red_descender"
PPO_TINY = PPOConfig(n_steps=64, batch_size=32, n_epochs=2, net_arch=(16,))


def seat_env():
    env = multilander_v0.parallel_env(reward="own", max_cycles=100)  # short episodes: truncations inside the test
    ctrl = {a: NoopController(env.observation_space(a), env.action_space(a)) for a in env.possible_agents if a != SEAT}
    return SeatEnv(lambda render_mode=None: multilander_v0.parallel_env(reward="own", max_cycles=100), SEAT, ctrl)


def train_params(use_learner: bool, steps: int = 256, ppo: PPOConfig = PPO_TINY) -> dict[str, torch.Tensor]:
    """Parameters after ``steps`` of our learner (``make_learner``) or of the SB3 model's own ``learn``."""
    from selfplay.engine import make_learner

    vec = DummyVecEnv([seat_env])
    vec.seed(1)
    probe = multilander_v0.parallel_env()
    model = make_model(ppo, probe.observation_space(SEAT), probe.action_space(SEAT), 1, seed=1)
    model.set_logger(configure(None, []))
    set_random_seed(5)
    if use_learner:
        learner = make_learner("d", model, 1, steps)
        obs = vec.reset()
        learner.begin(obs)
        for _ in range(steps):
            obs, r, dones, infos = vec.step(learner.act())
            truncated = [bool(i.get("TimeLimit.truncated")) for i in infos]
            learner.record(obs, r, dones, truncated, [i.get("terminal_observation") for i in infos])
    else:
        model.set_env(vec)
        model.learn(steps)
    return {k: v.clone() for k, v in model.policy.state_dict().items()}


def test_learner_reproduces_sb3_learn():
    ours, sb3 = train_params(True), train_params(False)
    initial = train_params(True, steps=0)
    for key in sb3:
        torch.testing.assert_close(ours[key], sb3[key], atol=1e-6, rtol=1e-5)
    assert any(not torch.equal(initial[k], sb3[k]) for k in sb3)  # and training did change them


def test_reward_scaler_matches_running_return_std():
    scaler = RewardScaler(n_envs=1, gamma=0.9)
    rewards = np.random.default_rng(0).normal(size=200)
    returns, seen = 0.0, []
    for r in rewards:
        out = scaler(np.array([r]), [False])
        returns = returns * 0.9 + r
        seen.append(returns)
        np.testing.assert_allclose(out[0], np.clip(r / np.sqrt(np.var(seen) + 1e-8), -10, 10), rtol=0.2)
    assert scaler.state()["count"] > 199


def test_snapshot_is_a_frozen_deep_copy():
    probe = multilander_v0.parallel_env()
    model = make_model(PPO_TINY, probe.observation_space(SEAT), probe.action_space(SEAT), 1, seed=0)
    frozen = snapshot(model.policy)
    before = {k: v.clone() for k, v in frozen.state_dict().items()}
    with torch.no_grad():
        for p in model.policy.parameters():
            p.add_(1.0)
    after = frozen.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)
    assert all(not p.requires_grad for p in frozen.parameters())
    obs = np.zeros((3, 32), np.float32)
    actions, _ = frozen.predict(obs, deterministic=True)
    assert actions.shape == (3,)


PPO_LSTM = PPOConfig(policy="MlpLstmPolicy", lstm_hidden_size=8, n_steps=64, batch_size=32, n_epochs=2, net_arch=(16,))


def test_recurrent_learner_reproduces_recurrent_ppo_learn():
    ours, contrib = train_params(True, 192, PPO_LSTM), train_params(False, 192, PPO_LSTM)
    initial = train_params(True, 0, PPO_LSTM)
    for key in contrib:
        torch.testing.assert_close(ours[key], contrib[key], atol=1e-6, rtol=1e-5)
    assert any(not torch.equal(initial[k], contrib[k]) for k in contrib)
    assert any("lstm" in k for k in contrib)


def test_recurrent_snapshot_is_a_frozen_deep_copy_with_its_lstm():
    probe = multilander_v0.parallel_env()
    model = make_model(PPO_LSTM, probe.observation_space(SEAT), probe.action_space(SEAT), 1, seed=0)
    frozen = snapshot(model.policy)
    assert frozen.lstm_actor.hidden_size == 8
    before = {k: v.clone() for k, v in frozen.state_dict().items()}
    with torch.no_grad():
        for p in model.policy.parameters():
            p.add_(1.0)
    assert all(torch.equal(before[k], v) for k, v in frozen.state_dict().items())


def test_drivers_round_trip_through_their_text():
    for driver in (
        PolicyDriver("red_descender"),
        SnapshotDriver("car"),
        ScriptedDriver("noop"),
        ScriptedDriver("heuristic"),
    ):
        assert parse_driver(str(driver)) == driver
    assert (str(PolicyDriver("car")), str(SnapshotDriver("car")), str(ScriptedDriver("random"))) == (
        "policy:car",
        "snapshot:car",
        "random",
    )
    for text in ("", "policy:", "snapshot:", "league:car"):
        with pytest.raises(ValueError, match="unknown driver"):
            parse_driver(text)


STORED_SCHEDULE = json.loads("""{"frozen": [], "name": "selfplay", "phases": [{"deterministic_opponents": true,
  "env_options": {}, "name": "selfplay", "rotation_rollouts": 1, "slots": [
  {"drivers": {"car_0": "policy:car", "car_1": "snapshot:car"}, "learners": ["car"], "pool_drivers": {}},
  {"drivers": {"car_0": "snapshot:car", "car_1": "policy:car"}, "learners": ["car"], "pool_drivers": {}}],
  "steps": 50000}], "players": {"car": {"car": "car"}}, "policies": {"car": "car_0"}, "rotation": "round_robin"}""")
"""run.json's "schedule" of a racing selfplay run, as written before drivers were typed."""


def test_a_stored_schedule_loads_and_is_written_back_the_same():
    paradigm = Paradigm.from_dict(STORED_SCHEDULE)
    assert paradigm.phases[0].slots[1].drivers == {"car_0": SnapshotDriver("car"), "car_1": PolicyDriver("car")}
    assert paradigm.phases[0].deterministic_opponents and paradigm.policies == {"car": "car_0"}
    assert json.loads(json.dumps(paradigm.to_dict())) == STORED_SCHEDULE


@pytest.mark.parametrize(
    "env, name",
    [("lander", p) for p in ("single", "sct", "fot", "selfplay", "foundation")]
    + [("racing", p) for p in ("single", "sct", "fot", "selfplay", "alternating")],
)
def test_every_paradigm_round_trips_through_run_json(env, name):
    cfg = TrainConfig.from_dict(
        {"env": env, "paradigm": name, "pool": "history" if name in ("fot", "selfplay") else "latest"}
    )
    paradigm = build_paradigm(cfg, get_env(env), get_env(env).make())
    stored = json.loads(json.dumps(paradigm.to_dict()))
    drivers = [d for phase in stored["phases"] for slot in phase["slots"] for d in slot["drivers"].values()]
    assert all(isinstance(d, str) for d in drivers)  # run.json keeps the driver text
    assert Paradigm.from_dict(stored) == paradigm


def test_engine_sets_every_attribute_in_init_and_refuses_what_is_not_a_driver():
    probe = multilander_v0.parallel_env()
    model = make_model(PPO_TINY, probe.observation_space(SEAT), probe.action_space(SEAT), 1, seed=0)
    model.set_logger(configure(None, []))
    paradigm = seat_alone(list(probe.possible_agents), SEAT, "d", 64, {"reward": "own"})
    engine = Engine("lander", paradigm, {"d": model}, 1, seed=0, env_options={"max_cycles": 40})
    attributes = set(vars(engine))
    engine.run()
    assert set(vars(engine)) == attributes and engine.state.env_steps == 64
    assert engine.learner_seat == {"d": SEAT} and set(engine.drivers) == set(probe.possible_agents) - {SEAT}
    text_driver = Phase("old", 64, (Slot({SEAT: "policy:d"}, ("d",)),))  # a string where a driver belongs
    bad = Paradigm("single", "simultaneous", {"d": SEAT}, (), (text_driver,), {})
    with pytest.raises(TypeError, match="not a driver"):
        Engine("lander", bad, {"d": model}, 1, seed=0).run()
