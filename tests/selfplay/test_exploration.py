"""Exploration settings (seed 003): schedule values, the exploring distributions and their on-policy
log-probabilities, greedy acting unchanged, neutral settings bit-identical to plain PPO, worker processes."""

import math

import numpy as np
import pandas as pd
import pytest
import torch
from gymnasium import spaces
from stable_baselines3 import PPO
from torch.distributions import Categorical

from selfplay.commands.cli import main
from selfplay.config import PPOConfig
from selfplay.exploration import (
    EpsilonGaussian,
    Exploration,
    Explorer,
    ExploringCategorical,
    ExploringPolicy,
    linear,
)
from selfplay.learners import make_learner
from tests.selfplay.test_engine import seat_model

SEED003 = PPOConfig(  # the thesis's schedules over its first 50k steps
    ent_coef=1.0,
    ent_coef_end=0.05,
    epsilon=1.0,
    epsilon_end=0.05,
    temperature=1000.0,
    temperature_end=0.05,
    exploration_steps=50_000,
)


def values_at(ppo: PPOConfig, samples: int) -> tuple[float, Exploration]:
    explorer = Explorer(ppo, spaces.Discrete(4))
    explorer.start = samples
    return explorer.values()


def test_schedules_move_linearly_over_their_span_then_hold():
    assert [linear(1.0, 0.05, 50_000, t) for t in (0, 25_000, 50_000, 80_000)] == [1.0, 0.525, 0.05, 0.05]
    assert linear(0.3, 0.0, 0, 10**9) == 0.3  # no span: the start holds
    ent_coef, e = values_at(SEED003, 10_000)
    assert ent_coef == pytest.approx(0.81) and e.epsilon == pytest.approx(0.81)
    assert e.temperature == pytest.approx(1000 - 0.2 * 999.95) and e.entropy_scale is None and e.bonus == ()
    assert values_at(SEED003, 60_000) == (0.05, Exploration(epsilon=0.05, temperature=0.05))


def test_the_entropy_variants_temper_the_regularised_softmax():
    beta = values_at(PPOConfig(**{**vars(SEED003), "entropy_softmax": "beta"}), 25_000)
    assert beta[1].entropy_scale == pytest.approx(1 / 0.525)  # sigma = beta: softmax(logits / beta)
    annealed = values_at(PPOConfig(**{**vars(SEED003), "entropy_softmax": "annealed"}), 25_000)
    assert annealed[1].entropy_scale == pytest.approx(0.525 / 500.5)  # beta / sigma, sigma 1000 -> 1
    assert values_at(PPOConfig(**{**vars(SEED003), "entropy_softmax": "annealed"}), 50_000)[1].entropy_scale == 0.05


def test_ucb_bonus_comes_from_the_counts_at_the_rollouts_start():
    explorer = Explorer(PPOConfig(ucb_c=0.5), spaces.Discrete(3))
    explorer.observe(np.array([1, 2, 2]))
    explorer.observe(np.array([2]))

    class Model:
        num_timesteps, ent_coef = 4, 0.0
        policy = None

    explorer.start_rollout(Model())
    explorer.observe(np.array([0, 0]))  # counted, but the rollout in progress keeps its bonus
    bonus = explorer.values()[1].bonus
    np.testing.assert_allclose(bonus, 0.5 * np.sqrt(2 * math.log(4) / np.array([1, 1, 3])))
    assert explorer.state()["counts"] == [2, 1, 3] and explorer.state()["start_counts"] == [0, 1, 3]


def test_the_discrete_mixture_is_what_is_sampled_and_scored():
    logits = torch.tensor([[2.0, 0.0, -1.0, 0.5]])
    e = Exploration(epsilon=0.2, temperature=2.0, bonus=(0.0, 1.0, 0.0, 0.0))
    dist = ExploringCategorical(4, e).proba_distribution(logits)
    expected = 0.8 * torch.softmax(logits / 2 + torch.tensor([0.0, 1.0, 0.0, 0.0]), -1) + 0.05
    actions = torch.arange(4)
    torch.testing.assert_close(dist.log_prob(actions).exp(), expected[0])
    torch.testing.assert_close(dist.entropy(), Categorical(probs=expected).entropy())
    assert dist.mode().tolist() == [0]  # the policy's own argmax, not the explored one
    torch.manual_seed(0)
    draws = torch.stack([dist.sample() for _ in range(20_000)]).flatten()
    shares = torch.bincount(draws, minlength=4) / len(draws)
    torch.testing.assert_close(shares, expected[0], atol=0.015, rtol=0)
    tempered = ExploringCategorical(4, Exploration(entropy_scale=3.0)).proba_distribution(logits)
    torch.testing.assert_close(tempered.entropy(), Categorical(logits=logits * 3).entropy())
    torch.testing.assert_close(tempered.log_prob(actions), Categorical(logits=logits[0]).log_prob(actions))


def test_the_box_mixture_is_a_density_and_its_samples_follow_it():
    low, high = torch.tensor([-1.0]), torch.tensor([1.0])
    dist = EpsilonGaussian(1, low, high, epsilon=0.3).proba_distribution(
        torch.tensor([[0.3]]), torch.log(torch.tensor([0.5]))
    )
    grid = torch.linspace(-4, 4, 80_001).unsqueeze(-1)
    density = dist.log_prob(grid.unsqueeze(1).squeeze(-1)).exp()
    assert float(torch.trapezoid(density, grid.flatten())) == pytest.approx(1.0, abs=1e-3)
    assert float(density[grid.flatten() > 1.01].max()) < 0.7 * 0.8  # outside the Box: the Gaussian's part only
    torch.manual_seed(0)
    dist = EpsilonGaussian(1, low, high, 0.3).proba_distribution(
        torch.full((50_000, 1), 0.3), torch.log(torch.tensor([0.5]))
    )
    below = float((dist.sample() < 0).float().mean())
    expected = 0.7 * 0.5 * (1 + math.erf((0 - 0.3) / 0.5 / math.sqrt(2))) + 0.3 * 0.5
    assert below == pytest.approx(expected, abs=0.01)
    assert dist.entropy() is None and dist.mode().flatten()[0].item() == pytest.approx(0.3)


EXPLORING = PPOConfig(
    n_steps=64, batch_size=32, n_epochs=2, net_arch=(16,), epsilon=0.3, temperature=3.0, ucb_c=1.0, ent_coef=0.1
)


def collected_rollout(ppo: PPOConfig):
    """A model and its learner after one full rollout of the lander's red descender (others noop)."""
    vec, model = seat_model(ppo)
    learner = make_learner("d", model, 1, 1_000, explorer=Explorer(ppo, model.action_space))
    learner.begin(vec.reset())
    learner.explorer.observe(np.array([0, 0, 0, 1]))  # counts from before: the bonus is not flat
    learner.explorer.start_rollout(model)
    while True:
        obs, r, dones, infos = vec.step(learner.act())
        truncated = [bool(i.get("TimeLimit.truncated")) for i in infos]
        if learner.record(obs, r, dones, truncated, [i.get("terminal_observation") for i in infos]):
            return model, learner


def test_the_rollout_stores_the_log_probabilities_the_update_optimises():
    model, _ = collected_rollout(EXPLORING)
    assert isinstance(model.policy, ExploringPolicy) and model.policy.exploration.bonus
    buffer = model.rollout_buffer
    obs = torch.as_tensor(buffer.observations.reshape(len(buffer.observations), -1))
    actions = torch.as_tensor(buffer.actions.flatten())
    with torch.no_grad():
        _, log_prob, _ = model.policy.evaluate_actions(obs, actions)
        stored = torch.as_tensor(buffer.log_probs.flatten())
        torch.testing.assert_close(log_prob, stored)  # PPO's first ratio is exactly 1: on-policy
        explored = model.policy.exploration
        model.policy.exploration = Exploration()
        _, plain, _ = model.policy.evaluate_actions(obs, actions)
        model.policy.exploration = explored
    assert not torch.allclose(plain, stored)  # and the mixture is not the plain policy
    greedy = model.policy.predict(obs.numpy(), deterministic=True)[0]
    model.policy.exploration = Exploration()
    assert np.array_equal(greedy, model.policy.predict(obs.numpy(), deterministic=True)[0])  # greedy unchanged


def test_exploring_checkpoints_load_as_plain_sb3_models_and_act_greedily_the_same(tmp_path):
    model, _ = collected_rollout(EXPLORING)
    model.save(tmp_path / "m.zip")
    loaded = PPO.load(tmp_path / "m.zip", device="cpu")
    obs = model.rollout_buffer.observations.reshape(64, -1)
    assert loaded.policy.exploration == Exploration()  # a loaded policy acts as its own softmax says
    assert np.array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


def params_after(tmp_path, name: str, tiny, *sets: str, workers: str = "1") -> dict[str, torch.Tensor]:
    """Every policy's parameters (``POLICY/NAME``) at the end of a tiny SCT run with these ``--set``s."""
    out = tmp_path / name
    extra = [a for s in sets for a in ("--set", s)]
    argv = ["train", "--paradigm", "sct", "--timesteps", "128", *tiny, "--workers", workers, *extra, "--out", str(out)]
    assert main(argv) == 0
    found = {}
    for path in sorted((out / "checkpoints" / "128").glob("*.zip")):
        weights = PPO.load(path, device="cpu").policy.state_dict()
        found |= {f"{path.stem}/{k}": v for k, v in weights.items()}
    assert len(found) > 4 * 4
    return found


NEUTRAL_SETS = ("ppo.exploration_steps=64", "ppo.epsilon=0", "ppo.temperature=1", "ppo.ucb_c=0")
EXPLORING_SETS = ("ppo.exploration_steps=96", "ppo.epsilon=0.6", "ppo.epsilon_end=0.1", "ppo.ucb_c=0.5")
EXPLORING_SETS += ("ppo.temperature=4", "ppo.ent_coef=0.2", "ppo.ent_coef_end=0.02", "ppo.entropy_softmax=beta")


@pytest.mark.parametrize("workers", ["1", "2"])
def test_neutral_settings_train_plain_ppo_bit_for_bit_and_exploring_ones_whatever_the_workers(tmp_path, tiny, workers):
    plain = params_after(tmp_path, "plain", tiny, workers=workers)
    neutral = params_after(tmp_path, "neutral", tiny, *NEUTRAL_SETS, workers=workers)
    assert all(torch.equal(plain[k], neutral[k]) for k in plain)
    exploring = params_after(tmp_path, "exploring", tiny, *EXPLORING_SETS, workers=workers)
    assert not all(torch.equal(plain[k], exploring[k]) for k in plain)
    if workers == "2":  # the worker process's update is this process's, bit for bit
        here = params_after(tmp_path, "exploring_here", tiny, *EXPLORING_SETS, workers="1")
        assert all(torch.equal(here[k], exploring[k]) for k in here)


def test_an_entropy_schedule_alone_moves_the_coefficient_of_every_update_path(tmp_path, tiny):
    """Plain policies with an entropy schedule keep SB3's MlpPolicy, so SCT's same-shaped pairs act and train
    fused (selfplay/fused_ppo.py): the coefficient each update uses is the schedule's, here and in a worker."""
    sets = ("ppo.ent_coef=0.5", "ppo.ent_coef_end=0.01", "ppo.exploration_steps=96")
    here = params_after(tmp_path, "here", tiny, *sets, workers="1")
    there = params_after(tmp_path, "there", tiny, *sets, workers="2")
    assert all(torch.equal(here[k], there[k]) for k in here)
    constant = params_after(tmp_path, "constant", tiny, "ppo.ent_coef=0.5", workers="1")
    assert not all(torch.equal(here[k], constant[k]) for k in here)  # the schedule moved the coefficient
    logged = pd.read_csv(tmp_path / "here" / "logs" / "red_descender" / "progress.csv")["explore/ent_coef"]
    assert logged.tolist() == pytest.approx([0.5, 0.5 - 0.49 / 3, 0.5 - 0.98 / 3, 0.01])  # rollouts start 32 apart
