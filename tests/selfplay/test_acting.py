"""The one acting engine: what each cell (a seat of a game in progress) sees, and who acts for it."""

import numpy as np
from gymnasium import spaces

from selfplay.acting import Actors
from selfplay.config import PPOConfig
from selfplay.policies import make_model

VECTOR = spaces.Box(-10, 10, (2,), dtype=np.float32)
PIXELS = spaces.Box(0, 255, (4, 4, 3), dtype=np.uint8)
MOVES = spaces.Discrete(3)


class Constant:
    """A driver that answers ``value`` to everything and keeps what it was shown."""

    def __init__(self, value):
        self.value, self.seen = value, []

    def predict(self, obs, deterministic=False):
        self.seen.append((np.asarray(obs).copy(), deterministic))
        return np.full(len(obs), self.value), None


def actors(depth: int = 1, streams: int = 3) -> Actors:
    obs = {"a": VECTOR, "b": VECTOR, "eye": PIXELS}
    return Actors(obs, {"a": MOVES, "b": MOVES, "eye": MOVES}, streams, depth)


def first_obs(n: int = 3, t: float = 0.0) -> dict[str, np.ndarray]:
    rows = np.arange(n, dtype=np.float32)[:, None] + t
    return {"a": np.hstack([rows, rows]), "b": -np.hstack([rows, rows]), "eye": np.full((n, 4, 4, 3), t, np.uint8)}


def test_each_cell_is_driven_by_its_binding_in_one_pass_per_driver():
    acting = actors()
    acting.start(range(3), first_obs())
    one, two, greedy = Constant(1), Constant(2), Constant(3)
    acting.bind("a", one, 0, deterministic=False)
    acting.bind("b", two, 0, streams=[0, 2])
    acting.bind("b", greedy, 0, streams=[1])
    acting.bind("eye", one, 1, deterministic=False)  # the same driver, seeing frames: its own pass
    chosen = acting.act([(0, "a"), (1, "b"), (2, "a"), (0, "b"), (2, "b"), (1, "eye")])
    assert chosen == {(0, "a"): 1, (1, "b"): 3, (2, "a"): 1, (0, "b"): 2, (2, "b"): 2, (1, "eye"): 1}
    (rows, deterministic), (frames, _) = one.seen
    assert rows.tolist() == [[0, 0], [2, 2]] and not deterministic  # a's copies 0 and 2, in the cells' order
    assert frames.shape == (1, 3, 4, 4)  # the pixel seat channel-first
    assert two.seen[0][0].tolist() == [[0, 0], [-2, -2]] and two.seen[0][1]  # b's copies 0 and 2, greedy


def test_views_are_the_observation_stacked_frames_or_a_window_of_transitions():
    acting = actors(depth=2)
    acting.start(range(3), first_obs())
    np.testing.assert_array_equal(acting.view("a", 1), first_obs()["a"])
    assert acting.view("a", 2).shape == (3, 2 + 2 * (2 + 3 + 1))  # [o_t | 2 transitions [o, one-hot a, r]]
    after = first_obs(t=5.0)
    acting.push(
        [1], {s: v[[1]] for s, v in after.items()}, {"a": [2], "b": [0], "eye": [1]}, {s: np.ones(1) for s in after}
    )
    np.testing.assert_array_equal(acting.view("a", 1, [0, 1]), [[0, 0], [6, 6]])  # stream 1 moved on, 0 did not
    window = acting.view("a", 2, [1])[0, 2:].reshape(2, -1)
    assert window[0].tolist() == [1, 1, 0, 0, 0, 0] and window[1].tolist() == [6, 6, 0, 0, 1, 1]  # o, a=2, r=1
    frames = acting.view("eye", 2, [1])[0]
    assert frames[:3].max() == 0 and frames[3:].min() == 5  # the older frame, then the newest
    assert (
        acting.is_raw("a", 1) and not acting.is_raw("a", 2) and not acting.is_raw("eye", 1) and acting.is_raw("eye", 0)
    )
    acting.start([1], {s: v[[1]] for s, v in first_obs().items()})  # a new episode: zeros before its first step
    assert acting.view("a", 2, [1])[0].tolist() == [1, 1, *[0] * 6, 1, 1, 0, 0, 0, 0]


def recurrent_policy():
    ppo = PPOConfig(policy="MlpLstmPolicy", lstm_hidden_size=8, n_steps=8, batch_size=8, net_arch=(8,))
    return make_model(ppo, VECTOR, MOVES, n_envs=1, seed=0).policy


def probabilities(policy, obs, state, start):
    import torch

    with torch.no_grad():
        features = policy.extract_features(torch.as_tensor(obs), policy.pi_features_extractor)
        latent, new_state = policy._process_sequence(features, state, torch.as_tensor(start), policy.lstm_actor)
        return policy.action_net(policy.mlp_extractor.forward_actor(latent)).numpy(), new_state


def test_a_recurrent_policy_carries_one_state_per_cell_and_starts_afresh():
    policy = recurrent_policy()
    acting = actors(streams=2)
    acting.start(range(2), first_obs(2))
    acting.bind("a", policy, 1)
    acting.bind("b", policy, 1)  # the same policy at two seats: two states per game
    rng = np.random.default_rng(0)
    steps = [rng.uniform(-3, 3, (2, 2)).astype(np.float32) for _ in range(4)]
    chosen = []
    for obs in steps:
        acting.push(range(2), {"a": obs, "b": -obs})
        chosen.append(acting.act([(0, "a"), (1, "a"), (0, "b"), (1, "b")]))
    for cell in [(0, "a"), (1, "b")]:  # each cell as SB3's predict plays it alone, state carried
        sign = 1 if cell[1] == "a" else -1
        state, start = None, np.ones(1)
        for t, obs in enumerate(steps):
            alone, state = policy.predict(sign * obs[cell[0] : cell[0] + 1], state, start, deterministic=True)
            start = np.zeros(1)
            assert chosen[t][cell] == alone[0]
    states = acting._stateful[id(policy)][1].states
    assert set(states) == {(0, "a"), (1, "a"), (0, "b"), (1, "b")}
    acting.start([1], {s: v[[1]] for s, v in first_obs(2).items()})  # a new episode in game 1
    assert set(states) == {(0, "a"), (0, "b")}
    acting.bind("a", policy, 1, streams=[0])  # a new binding: zeros again
    assert set(states) == {(0, "b")}


def test_fused_greedy_acting_picks_what_each_policy_picks():
    ppo = PPOConfig(n_steps=8, batch_size=8, net_arch=(8,))
    policies = [make_model(ppo, VECTOR, MOVES, n_envs=1, seed=s).policy for s in (0, 1, 2)]
    acting = actors(streams=4)
    obs = first_obs(4)
    obs["a"] = np.random.default_rng(1).uniform(-5, 5, (4, 2)).astype(np.float32)
    acting.start(range(4), obs)
    acting.bind("a", policies[0], 1, streams=[0, 1])
    acting.bind("a", policies[1], 1, streams=[2])
    acting.bind("a", policies[2], 1, streams=[3])
    cells = [(k, "a") for k in range(4)]
    fused = acting.act(cells, fuse=True)
    alone = {}
    for policy, streams in zip(policies, ([0, 1], [2], [3])):
        alone.update(zip([(k, "a") for k in streams], policy.predict(obs["a"][streams], deterministic=True)[0]))
    assert fused == alone
    latent = {}
    assert acting.act(cells, forward=lambda driver, x, members: latent.setdefault(id(driver), np.full(len(x), 7))) == {
        c: 7 for c in cells
    }
    assert len(latent) == 3  # forward saw every driver (and fusing stood aside)
