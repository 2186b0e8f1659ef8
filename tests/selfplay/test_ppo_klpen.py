from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3.common.evaluation import evaluate_policy

from selfplay.commands.cli import main
from selfplay.ppo_klpen import PPOKLPenalty, update_beta
from tests.conftest import TINY, run_json, selected


@pytest.mark.parametrize(
    "kl, expected",
    [(0.001, 0.5), (0.0066, 0.5), (0.0067, 1.0), (0.01, 1.0), (0.0149, 1.0), (0.0151, 2.0), (0.2, 2.0)],
)
def test_beta_rule_on_synthetic_kl(kl, expected):
    assert update_beta(1.0, kl, kl_target=0.01) == pytest.approx(expected)


@pytest.mark.parametrize("kl, expected", [(0.5, 1 / 1.5), (0.89, 1 / 1.5), (0.9, 1.0), (1.1, 1.0), (1.11, 1.5)])
def test_tf_agents_beta_rule_with_a_tolerance(kl, expected):
    """Seed 002's runs: target 1.0, tolerance 0.1, beta moved by a factor 1.5 outside [0.9, 1.1]."""
    assert update_beta(1.0, kl, kl_target=1.0, tolerance=0.1) == pytest.approx(expected)


def test_beta_stays_within_bounds():
    beta = 1.0
    for _ in range(100):
        beta = update_beta(beta, 0.0, 0.01)
    assert beta > 0


def learn_cartpole(path: Path) -> tuple[float, float, float, float, Path]:
    """PPOKLPenalty trained on CartPole and saved to ``path``: its mean return before and after training, its
    adapted penalty weight, its KL target and ``path``. Computed once, for the tests that share it."""
    torch.manual_seed(0)
    env = gym.make("CartPole-v1")
    model = PPOKLPenalty("MlpPolicy", env, n_steps=512, batch_size=64, n_epochs=5, seed=0, device="cpu")
    before, _ = evaluate_policy(model, env, n_eval_episodes=10, deterministic=False)  # sampling: ~20 steps
    model.learn(6_000)  # 12 rollouts of 512 steps
    # Greedy actions over 20 episodes: a sampled evaluation of an early policy swings with the CPU's float order
    # (another machine's CI saw 91 where this one sees 257), and "learns" needs only a clear multiple of random,
    # so the episodes stop at 200 steps (CartPole's own limit is 500). Measured for seeds 0-4: 163 to 200 (304 to
    # 487 without the cap), and 21 to 28 before training.
    capped = gym.make("CartPole-v1", max_episode_steps=200)
    after, _ = evaluate_policy(model, capped, n_eval_episodes=20, deterministic=True)
    model.save(path)
    return before, after, model.kl_beta, model.kl_target, path


def shared_jobs(items, folders) -> list[tuple[str, Callable, tuple]]:
    if not selected(items, test_learns_cartpole_and_saves_beta):
        return []
    return [("ppo_klpen cartpole", learn_cartpole, (folders.mktemp("cartpole") / "m.zip",))]


def test_learns_cartpole_and_saves_beta(shared):
    before, after, beta, target, path = shared.result("ppo_klpen cartpole")
    assert after > max(3 * before, 60)
    assert beta != 1.0  # the rule moved it
    loaded = PPOKLPenalty.load(path, device="cpu")
    assert loaded.kl_beta == beta and loaded.kl_target == target


def test_engine_trains_ppo_klpen_and_tournament_loads_it(tmp_path):
    out = tmp_path / "kl"
    assert (
        main(
            [
                "train",
                "--paradigm",
                "fot",
                "--algo",
                "ppo_klpen",
                "--timesteps",
                "64",
                "--out",
                str(out),
                *TINY,
            ]
        )
        == 0
    )
    info = run_json(out)
    assert {r["algo"] for r in info["policies"].values()} == {"ppo_klpen"}
    import pandas as pd

    df = pd.read_csv(out / "logs" / "red_descender" / "progress.csv")
    assert "train/kl_beta" in df and np.isfinite(df["train/approx_kl"]).all()
    assert (
        main(
            [
                "tournament",
                str(out),
                "--anchors",
                "random",
                "--seeds",
                "1",
                "--bootstrap",
                "10",
                "--out",
                str(tmp_path / "t"),
                "--no-progress",
            ]
        )
        == 0
    )
