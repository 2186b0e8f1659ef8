"""Batched matches with pixel policies: frame-stacked CnnPolicy and recurrent CnnLstmPolicy."""

import io
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from envs.registry import get_env
from selfplay.commands.cli import main
from tests.conftest import TINY
from tournaments import matches
from tournaments.matches import plan_matches
from tournaments.players import expand_runs
from tournaments.store import records_frame

PIXELS = [
    "--env",
    "racing",
    "--set",
    "env_options.obs_type=pixels",
    "--set",
    "env_options.max_cycles=120",
    "--paradigm",
    "sct",
    "--rotation",
    "round_robin",
    "--rotation-steps",
    "32",
    "--timesteps",
    "64",
]


def drive_forward(zip_path: Path) -> None:
    """Full gas and a strongly image-dependent steering on the policy's mean action, so the cars' paths differ."""
    with zipfile.ZipFile(zip_path) as z:
        members = {n: z.read(n) for n in z.namelist()}
    state = torch.load(io.BytesIO(members["policy.pth"]), weights_only=True)
    state["action_net.bias"][1] = 1.0
    state["action_net.weight"][0] *= 100.0
    buf = io.BytesIO()
    torch.save(state, buf)
    members["policy.pth"] = buf.getvalue()
    with zipfile.ZipFile(zip_path, "w") as z:
        for name, data in members.items():
            z.writestr(name, data)


@pytest.fixture(scope="session")
def pixel_runs(tmp_path_factory) -> list[Path]:
    """A frame-stacked CnnPolicy run and a CnnLstmPolicy run on racing pixels, trained once."""
    root = tmp_path_factory.mktemp("pixel_runs")
    runs = {
        "cnn": ["--set", "ppo.policy=CnnPolicy", "--set", "ppo.frame_stack=3"],
        "lstm": ["--set", "ppo.policy=CnnLstmPolicy", "--set", "ppo.lstm_hidden_size=16"],
    }
    for name, extra in runs.items():
        assert main(["train", *PIXELS, *extra, "--checkpoints", "64", "--out", str(root / name), *TINY]) == 0
        for zip_path in (root / name / "checkpoints" / "64").glob("*.zip"):
            drive_forward(zip_path)
    return [root / name for name in runs]


def test_tournament_between_pixel_runs_end_to_end(pixel_runs, tmp_path, capsys):
    out = tmp_path / "t"
    assert (
        main(
            [
                "tournament",
                *map(str, pixel_runs),
                "--seeds",
                "1",
                "--bootstrap",
                "10",
                "--out",
                str(out),
                "--no-progress",
            ]
        )
        == 0
    )
    games = pd.read_csv(out / "matches.csv")
    assert len(games) == 12  # 4 cars (2 per run): 6 pairings, each with the grid swapped
    assert (games["steps"] <= 120).all()
    assert len(pd.read_csv(out / "ratings.csv")) == 4


@pytest.mark.slow
def test_batched_games_play_exactly_like_one_at_a_time(pixel_runs, monkeypatch):
    """Per-game frame stacks and LSTM states: batching games must not mix them up."""
    players, run_set = expand_runs(pixel_runs)
    specs = [s for s in plan_matches(players, 1) if s.a.run != s.b.run]  # CnnPolicy vs CnnLstmPolicy: 8 games
    entry, options = get_env("racing"), dict(run_set.env_options)
    step = matches.Game.step
    actions: dict = {}

    def recording_step(game, chosen):
        actions[(game.spec.key, game.steps)] = np.concatenate([chosen[s] for s in sorted(chosen)])
        return step(game, chosen)

    monkeypatch.setattr(matches.Game, "step", recording_step)
    results, played = {}, {}
    for name, play in (("batched", matches.play_batched), ("naive", matches.play_naive)):
        rows: list = []
        actions.clear()
        play(specs, entry, options, matches.PolicyCache(run_set.records), rows.append)
        results[name] = (
            records_frame(rows).set_index("game").sort_index()[["return_a", "return_b", "steps", "progress"]]
        )
        played[name] = dict(actions)
    assert played["batched"].keys() == played["naive"].keys()
    for key, batched in played["batched"].items():
        np.testing.assert_allclose(batched, played["naive"][key], atol=1e-4, err_msg=str(key))
    pd.testing.assert_frame_equal(results["batched"], results["naive"])
    assert results["naive"]["return_a"].nunique() > 1  # the cars drove differently: the test compares something


def test_stacked_and_forked_engines_play_the_naive_loops_games(lander_runs):
    """The greedy stacked forward pass (MLP policies of one shape together) and forked workers change nothing."""
    players, run_set = expand_runs([lander_runs / "sct", lander_runs / "fot"])
    specs = plan_matches(players, 1)
    entry = get_env("lander")
    results = {}
    for name in ("batched", "workers", "naive"):
        rows: list = []
        cache = matches.PolicyCache(run_set.records)
        if name == "workers":
            matches.play_in_workers(specs, entry, {}, cache, rows.append, False, 2)
        else:
            getattr(matches, f"play_{name}")(specs, entry, {}, cache, rows.append)
        results[name] = records_frame(rows).set_index("game").sort_index()[["return_a", "return_b", "steps", "places"]]
    pd.testing.assert_frame_equal(results["batched"], results["naive"])
    pd.testing.assert_frame_equal(results["workers"], results["naive"])
    assert len(results["naive"]) == len(specs) == 12 and results["naive"]["return_a"].nunique() > 1


def test_a_runs_last_checkpoint_plays_the_anchors_on_the_anchor_seeds():
    from selfplay.run import Player

    early, last = (Player(id=f"r@{s}:red", run="r", paradigm="sct", step=s, side="red") for s in (0, 64))
    other = Player(id="q@64:red", run="q", paradigm="sct", step=64, side="red")
    anchor = Player(id="noop", scripted="noop")
    specs = plan_matches([early, last, other, anchor], seeds=2, anchor_seeds=5)
    games = pd.Series([tuple(p.id for p in s.players) for s in specs]).value_counts()
    assert games[("noop", "r@64:red")] == games[("noop", "q@64:red")] == 10  # 5 seeds, sides swapped
    assert games[("noop", "r@0:red")] == games[("q@64:red", "r@64:red")] == 4  # 2 seeds: not a final vs an anchor
    assert len(plan_matches([early, last, other, anchor], seeds=6, anchor_seeds=5)) == 6 * 12  # never fewer
