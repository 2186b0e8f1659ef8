"""Frame histories must give policies what SB3's VecFrameStack + VecTransposeImage would."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack, VecTransposeImage

from selfplay.observations import FrameHistory, TransitionHistory, is_pixels, policy_observation_space

FRAME = spaces.Box(0, 255, (40, 36, 3), dtype=np.uint8)


class Frames(gym.Env):
    """Random frames; episodes of 3 steps."""

    observation_space = FRAME
    action_space = spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self.observation_space.sample(), {}

    def step(self, action):
        self.t += 1
        return self.observation_space.sample(), 0.0, self.t == 3, False, {}


def test_history_matches_vec_frame_stack_then_transpose():
    env = Frames()
    env.observation_space.seed(0)
    sb3 = VecTransposeImage(VecFrameStack(DummyVecEnv([lambda: env]), 4, channels_order="last"))
    newest = lambda stacked: np.moveaxis(stacked[..., -3:, :, :], -3, -1)  # noqa: E731 - CHW stack -> newest HWC frame
    history = FrameHistory(1, 4, FRAME)
    obs = sb3.reset()
    history.start([0], newest(obs))
    np.testing.assert_array_equal(history.view(4), obs)  # zeros before the first frame
    for _ in range(7):  # two episode ends on the way
        obs, _, dones, infos = sb3.step(np.array([0]))
        if dones[0]:
            terminal = infos[0]["terminal_observation"]
            history.push([0], newest(terminal)[None])
            np.testing.assert_array_equal(history.view(4)[0], terminal)
            history.start([0], newest(obs))
        else:
            history.push([0], newest(obs))
        np.testing.assert_array_equal(history.view(4), obs)
    np.testing.assert_array_equal(history.view(2)[0], obs[0, -6:])  # fewer frames: the newest ones


def test_pixel_spaces():
    assert is_pixels(FRAME) and not is_pixels(spaces.Box(-1, 1, (32,), np.float32))
    assert policy_observation_space(FRAME, 4).shape == (12, 40, 36)
    vector = spaces.Box(-1, 1, (32,), np.float32)
    assert policy_observation_space(vector, 1) is vector


def test_a_view_longer_than_what_is_kept_is_refused_not_cut_short():
    frames = FrameHistory(2, 4, FRAME)
    assert frames.view(4).shape == (2, 12, 40, 36)
    for n in (0, 5):
        with pytest.raises(ValueError, match=f"{n} frames asked of a history of 4"):
            frames.view(n)
    window = TransitionHistory(2, 3, spaces.Box(-1, 1, (5,), np.float32), spaces.Discrete(4))
    assert window.view(0).shape == (2, 5) and window.view(3).shape[1] == 5 + 3 * window.steps.shape[-1]
    with pytest.raises(ValueError, match="4 transitions asked of a window of 3"):
        window.view(4)
