"""Models per policy type, and the recurrent actor's per-stream LSTM states."""

import numpy as np
import pytest
from gymnasium import spaces

from selfplay.config import PPOConfig
from selfplay.policies import RecurrentActor, make_model

PIXELS = spaces.Box(0, 255, (64, 64, 3), dtype=np.uint8)
ACTIONS = spaces.Box(np.array([-1, 0, 0], np.float32), np.array([1, 1, 1], np.float32))


@pytest.mark.parametrize("policy, frames, algo", [("CnnPolicy", 4, "PPO"), ("CnnLstmPolicy", 1, "RecurrentPPO")])
def test_pixel_models_are_built_channel_first_and_stacked(policy, frames, algo):
    ppo = PPOConfig(policy=policy, frame_stack=frames, lstm_hidden_size=8, n_steps=8, batch_size=8, net_arch=(8,))
    model = make_model(ppo, PIXELS, ACTIONS, n_envs=1, seed=0)
    assert type(model).__name__ == algo
    assert model.observation_space.shape == (3 * frames, 64, 64)
    assert type(model.policy.features_extractor).__name__ == "NatureCNN"


def test_recurrent_actor_keeps_one_state_per_stream():
    ppo = PPOConfig(policy="MlpLstmPolicy", lstm_hidden_size=8, n_steps=8, batch_size=8, net_arch=(8,))
    obs_space = spaces.Box(-1, 1, (5,), dtype=np.float32)
    policy = make_model(ppo, obs_space, ACTIONS, n_envs=1, seed=0).policy
    obs = np.random.default_rng(0).uniform(-1, 1, (6, 2, 5)).astype(np.float32)  # 6 steps of 2 streams
    actor = RecurrentActor(policy)
    together = [actor.predict(obs[t], deterministic=True, streams=["a", "b"])[0] for t in range(6)]
    for j, _stream in enumerate(("a", "b")):  # the same as running each stream alone through SB3's predict
        state, start = None, np.ones(1)
        for t in range(6):
            alone, state = policy.predict(obs[t, j : j + 1], state=state, episode_start=start, deterministic=True)
            start = np.zeros(1)
            np.testing.assert_allclose(together[t][j], alone[0], atol=1e-6)
    actor.start(["a"])  # a new episode: a's state is zeros again, b's carries on
    again = actor.predict(obs[0], deterministic=True, streams=["a", "b"])[0]
    np.testing.assert_allclose(again[0], together[0][0], atol=1e-6)
