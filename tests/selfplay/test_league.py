"""The league (selfplay.league): AlphaStar's matchmaking weights and branches, the payoff table, the freezing and
reset rules, and a league run that trains, resets its exploiters and never touches a frozen member."""

import hashlib
import json
import shutil
import sys
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import scipy.stats
import torch

from selfplay.checkpoints import zip_weights
from selfplay.commands.cli import main
from selfplay.config import PPOConfig, TrainConfig
from selfplay.league import League, Member, PayoffTable, before_monotonic_tail, league_players, pfsp
from selfplay.policies import make_model
from selfplay.run import checkpoint_player
from tests.conftest import killed_after, run_files, run_json

TURN = 512
"""Env steps of a turn in the watched league run (2 copies x 256 steps); every turn ends with a freeze."""
KILLED_AFTER = 1152
"""A checkpoint of the watched run in the middle of its third turn."""


def make_league(tmp_path, mains=1, main_exploiters=1, exploiters=1, **kw) -> League:
    cfg = TrainConfig(
        paradigm="league",
        league_main_agents=mains,
        league_main_exploiters=main_exploiters,
        league_exploiters=exploiters,
    )
    return League(tmp_path, ("descender", "attacker"), league_players(cfg), **kw)


def with_members(league: League, ids: list[str]) -> League:
    league.members = [Member(m, m.split("@")[0], int(m.split("@")[1])) for m in ids]
    return league


def assert_drawn_as(drawn: list[str], probabilities: dict[str, float]) -> None:
    ids = list(probabilities)
    assert set(drawn) <= set(ids), set(drawn) - set(ids)
    counts = np.array([drawn.count(i) for i in ids])
    expected = np.array([probabilities[i] for i in ids]) * len(drawn)
    assert scipy.stats.chisquare(counts, expected).pvalue > 0.001, (counts, expected)


def draws(league: League, player: str, n: int = 4000) -> list[str]:
    rng = np.random.default_rng(0)
    return [league.choose(player, rng) for _ in range(n)]


def test_pfsp_weightings_are_alphastars():
    x = np.array([0.0, 0.25, 0.5, 1.0])
    hard = (1 - x) ** 2
    assert pfsp(x, "hard") == pytest.approx(hard / hard.sum())
    variance = x * (1 - x)
    assert pfsp(x, "variance") == pytest.approx(variance / variance.sum())
    capped = np.array([0.5, 0.5, 0.5, 0.0])
    assert pfsp(x, "linear_capped") == pytest.approx(capped / capped.sum())
    assert pfsp([0.0, 1.0], "variance") == pytest.approx([0.5, 0.5])  # nothing to prefer: uniform


def test_only_snapshots_before_a_falling_tail_count_as_forgotten():
    assert before_monotonic_tail([0.9, 0.5, 0.8, 0.6, 0.2]) == 3  # up to the last rise
    assert before_monotonic_tail([0.9, 0.7, 0.2]) == 0  # newer snapshots are just stronger
    assert before_monotonic_tail([]) == 0


def test_the_payoff_table_keeps_both_sides_counts_draws_as_half_and_decays_old_games():
    table = PayoffTable(decay=0.5)
    assert table.win_rate("a", "b") == 0.5  # before any game
    table.record("a", "b", 1.0)
    table.record("a", "b", 0.5)
    # wins 1 * 0.5 + 0.5 = 1.0 over games 1 * 0.5 + 1 = 1.5
    assert table.win_rate("a", "b") == pytest.approx(1.0 / 1.5)
    assert table.win_rate("b", "a") == pytest.approx(0.5 / 1.5)
    table.record("b", "a", 0.0)
    assert table.win_rate("a", "b") == pytest.approx((1.0 * 0.5 + 1.0) / (1.5 * 0.5 + 1.0))


def test_a_league_exploiter_draws_every_member_by_the_capped_weighting(tmp_path):
    league = with_members(make_league(tmp_path), ["main_agent_0@0", "main_agent_0@100", "main_exploiter_0@50"])
    rates = {"main_agent_0@0": 0.9, "main_agent_0@100": 0.2, "main_exploiter_0@50": 0.6}
    for member, rate in rates.items():
        league.payoff.record("league_exploiter_0", member, rate)
    expected = pfsp(list(rates.values()), "linear_capped")
    assert_drawn_as(draws(league, "league_exploiter_0"), dict(zip(rates, expected)))


def test_a_main_exploiter_plays_the_main_agent_until_it_cannot_win_then_its_snapshots(tmp_path):
    league = with_members(make_league(tmp_path), ["main_agent_0@0", "main_agent_0@100", "league_exploiter_0@50"])
    league.payoff.record("main_exploiter_0", "main_agent_0", 0.5)  # wins some: the live main agent
    assert set(draws(league, "main_exploiter_0", 200)) == {"main_agent_0"}
    league.payoff.record("main_exploiter_0", "main_agent_0", 0.0)
    league.payoff.record("main_exploiter_0", "main_agent_0", 0.0)
    league.payoff.wins["main_exploiter_0"]["main_agent_0"] = 0.0  # wins nothing: a curriculum of its snapshots
    league.payoff.record("main_exploiter_0", "main_agent_0@0", 1.0)  # variance 0: never drawn
    league.payoff.record("main_exploiter_0", "main_agent_0@100", 0.5)
    assert set(draws(league, "main_exploiter_0", 200)) == {"main_agent_0@100"}


def test_a_main_agent_splits_its_turns_between_pfsp_verification_and_self_play(tmp_path):
    members = ["main_agent_0@0", "main_agent_0@100", "main_exploiter_0@50"]
    league = with_members(make_league(tmp_path), members)
    for member in members:
        league.payoff.record("main_agent_0", member, 0.5)
    league.payoff.record("main_agent_0", "main_exploiter_0@50", 0.0)  # an exploiter it loses to: 0.25 < 0.3
    rates = [league.payoff.win_rate("main_agent_0", m) for m in members]
    hard = dict(zip(members, 0.5 * pfsp(rates, "hard")))  # half the turns: PFSP over every member
    hard["main_exploiter_0@50"] += 0.15  # verification: the only exploiter snapshot, which beats it
    hard["main_agent_0"] = 0.35  # the rest: self-play (no games against itself: 0.5 > 0.3)
    assert_drawn_as(draws(league, "main_agent_0"), hard)


def test_freezing_waits_for_min_steps_then_a_win_rate_over_the_threshold_or_max_steps(tmp_path):
    league = with_members(
        make_league(tmp_path, threshold=0.7, min_steps=100, max_steps=1000), ["main_agent_0@0", "main_agent_0@9"]
    )
    player = league.player("league_exploiter_0")
    for member in ("main_agent_0@0", "main_agent_0@9"):
        league.payoff.record(player.name, member, 1.0)
    player.steps = 99
    assert not league.ready_to_freeze(player.name)  # beats everyone, too soon
    player.steps = 100
    assert league.ready_to_freeze(player.name)
    league.payoff.record(player.name, "main_agent_0@9", 0.0)  # 0.5 against one member
    assert not league.ready_to_freeze(player.name)
    player.steps = 1000
    assert league.ready_to_freeze(player.name)
    exploiter = league.player("main_exploiter_0")  # judged against the live main agents only
    exploiter.steps = 100
    league.payoff.record(exploiter.name, "main_agent_0", 1.0)
    assert league.ready_to_freeze(exploiter.name)


def test_freezing_keeps_the_weights_and_says_who_goes_back_to_the_start(tmp_path):
    league = make_league(tmp_path, reset_probability=0.25)
    spaces = gym.spaces.Box(-1.0, 1.0, (3,)), gym.spaces.Discrete(2)
    model = make_model(PPOConfig(net_arch=(4,), n_steps=8, batch_size=8), *spaces, n_envs=1, seed=0)
    models = {name: model for p in league.players for name in league.policies(p.name).values()}
    rng = np.random.default_rng(0)
    assert league.freeze("main_agent_0", 10, models, rng) is False
    assert league.freeze("main_exploiter_0", 20, models, rng) is True
    for probability, expected in ((0.0, {False}), (1.0, {True}), (0.5, {False, True})):
        league.reset_probability = probability
        assert {league.freeze("league_exploiter_0", 30 + i, models, rng) for i in range(6)} == expected
    member = tmp_path / "main_exploiter_0@20"
    assert sorted(p.name for p in member.iterdir()) == [
        "main_exploiter_0_attacker.zip",
        "main_exploiter_0_descender.zip",
    ]
    saved = zip_weights(member / "main_exploiter_0_attacker.zip")
    live = models["main_exploiter_0_attacker"].policy.state_dict()
    assert saved.keys() == live.keys() and all(torch.equal(saved[k], live[k]) for k in live)
    assert league.player("main_exploiter_0").steps == 0
    assert not list(tmp_path.glob(".tmp-*"))  # every member complete under its own name


def clone(module) -> dict:
    return {k: v.clone() for k, v in module.state_dict().items()}


WATCHED = TrainConfig.from_dict(
    TrainConfig(
        paradigm="league",
        timesteps=TURN * 6,
        n_envs=2,
        league_min_steps=32,
        league_max_steps=96,
        checkpoint_every=KILLED_AFTER,
    ).to_dict()
    | {"ppo": {"n_steps": TURN // 2, "batch_size": 64, "n_epochs": 1, "net_arch": [16]}}
)
"""The watched league run: every player frozen after each of its turns, its exploiters put back to the start."""


class Watch:
    """An on_step hook over a league run: every member file's digest when first seen, every turn's opponent
    weights checked against who the league drew, and each main exploiter's weights right after its freezes."""

    def __init__(self, folder):
        self.folder, self.digests, self.after_freeze, self.checked = folder, {}, {}, 0
        self.turn, self.live = None, {}

    def __call__(self, engine) -> None:
        for path in sorted((self.folder / "league").glob("*@*/*.zip")):
            name = f"{path.parent.name}/{path.name}"
            if name not in self.digests:
                self.digests[name] = hashlib.sha256(path.read_bytes()).hexdigest()
        league = engine.league
        if f"main_exploiter_0@{engine.state.env_steps}/main_exploiter_0_descender.zip" in self.digests:
            policy = engine.models["main_exploiter_0_descender"].policy
            self.after_freeze.setdefault(engine.state.env_steps, clone(policy))
        player = league.player_of(engine.slot.learners[0])
        turn = (engine.state.slot, tuple(sorted(engine.state.slot_start_rollouts.items())))
        if turn != self.turn:  # a turn's first step: nobody has learned since its opponent was bound
            self.turn, self.live = turn, {n: clone(m.policy) for n, m in engine.models.items()}
            if league.opponent not in [p.name for p in league.players]:
                member = league.member(league.opponent)
                for role, name in league.policies(member.player).items():
                    self.live[role] = zip_weights(self.folder / "league" / member.id / f"{name}.zip")
        for seat in engine.opponent_seats:
            role = engine.slot.drivers[seat].policy.removeprefix(player + "_")
            if league.opponent in [p.name for p in league.players]:  # a player's weights as the turn began
                expected = self.live[league.policies(league.opponent)[role]]
            else:  # a member's
                expected = self.live[role]
            acting = engine.drivers[seat].predictor.state_dict()
            assert all(torch.equal(acting[k], expected[k]) for k in expected), (engine.state.env_steps, seat)
            self.checked += 1


def watch_a_league(folder: Path) -> tuple[Path, Watch]:
    """The watched league run, trained in ``folder`` (computed once for the tests that share it, tests/conftest.py:
    seconds of training)."""
    from selfplay.commands.train import train

    out = folder / "run"
    watch = Watch(out)
    train(WATCHED, out, progress=False, workers=1, hooks={"on_step": [watch]})
    return out, watch


def shared_jobs(items, folders) -> list[tuple[str, Callable, tuple]]:
    wanted = any(item.module is sys.modules[__name__] and "watched_league" in item.fixturenames for item in items)
    return [("watched league", watch_a_league, (folders.mktemp("league"),))] if wanted else []


@pytest.fixture(scope="module")
def watched_league(shared) -> tuple[Path, Watch]:
    return shared.result("watched league")


@pytest.mark.slow(8)  # the first to ask trains the watched run, early, so the others find it trained
def test_a_league_run_plays_each_turn_against_the_weights_the_league_drew(watched_league):
    out, watch = watched_league
    league = json.loads((out / "checkpoints" / str(TURN * 6) / "state.json").read_text())["league"]
    kinds = {m["player"] for m in league["members"]}
    assert league["members"][0]["id"] == "main_agent_0@0"
    assert kinds == {"main_agent_0", "main_exploiter_0", "league_exploiter_0"}  # everyone was frozen
    assert watch.checked == TURN * 6 // 2 * 2  # every step's two opposing seats
    games = league["payoff"]["games"]
    # every player's turns (2 copies x 256 steps: an episode of 125 steps that begins in the turn ends in it)
    assert {"main_agent_0", "main_exploiter_0", "league_exploiter_0"} <= set(games)
    assert sum(games["main_exploiter_0"].values()) > 1.5  # two games or more, decayed
    assert set(run_json(out)["players"]) == {"main_agent_0", "main_exploiter_0", "league_exploiter_0"}


def test_a_league_run_never_touches_a_member_once_written(watched_league):
    out, watch = watched_league
    members = sorted(f"{path.parent.name}/{path.name}" for path in (out / "league").glob("*@*/*.zip"))
    assert members == sorted(watch.digests)
    for name in members:
        assert hashlib.sha256((out / "league" / name).read_bytes()).hexdigest() == watch.digests[name], name


def test_a_frozen_main_exploiter_goes_back_to_its_starting_weights(watched_league):
    out, watch = watched_league
    start = torch.load(out / "league" / "start" / "main_exploiter_0.pt", weights_only=True)["descender"]["policy"]
    assert len(watch.after_freeze) >= 2
    for step, weights in watch.after_freeze.items():
        member = zip_weights(out / "league" / f"main_exploiter_0@{step}" / "main_exploiter_0_descender.zip")
        assert any(not torch.equal(member[k], start[k]) for k in start), step  # it had learned something...
        assert all(torch.equal(weights[k], start[k]) for k in start), step  # ...and starts over


def test_a_member_is_a_player_of_its_own(watched_league, capsys):
    out, _ = watched_league
    member = f"{out}/league/main_agent_0@0"
    (player,) = checkpoint_player(member)
    assert player.id == f"{out.name}/league/main_agent_0@0" and player.policies["attacker"] == "main_agent_0_attacker"
    assert player.zip_for("attacker") == out / "league" / "main_agent_0@0" / "main_agent_0_attacker.zip"
    assert main(["play", "--players", member, "heuristic", "--episodes", "1", "--no-gif"]) == 0
    assert "red return" in capsys.readouterr().out
    assert main(["play", "--players", f"{out}/league/main_agent_0@7", "heuristic", "--no-gif"]) == 2
    err = capsys.readouterr().err.strip()
    assert "has no league member 'main_agent_0@7'; it has league_exploiter_0@" in err and len(err.splitlines()) == 1
    assert "main_agent_0@0, main_agent_0@512, main_agent_0@1024" in err  # by player, then step


def test_a_tournament_over_members_takes_every_frozen_member_and_the_last_checkpoint(watched_league):
    from tournaments.players import expand_runs

    out, _ = watched_league
    players, _ = expand_runs([out], "members")
    ids = [p.id for p in players]
    last = f"{out.name}@{TURN * 6}"
    assert ids[:3] == [f"{last}:main_agent_0", f"{last}:main_exploiter_0", f"{last}:league_exploiter_0"]
    members = sorted(p.name for p in (out / "league").glob("*@*"))
    assert sorted(ids[3:]) == sorted(f"{out.name}/league/{m}" for m in members)
    assert [p.id for p in expand_runs([out], "last")[0]] == ids[:3]


@pytest.mark.parametrize(
    "sets, message",
    [
        (["league_main_exploiters=0"], "league_main_exploiters must be a positive integer"),
        (["league_threshold=1.5"], "league_threshold must be in [0, 1]"),
        (["league_reset_probability=-0.1"], "league_reset_probability must be in [0, 1]"),
        (["league_min_steps=500", "league_max_steps=100"], "need 0 <= min <= max"),
        (["main_agent_0_descender.n_steps=64"], "drop policies.NAME.n_steps"),
    ],
)
def test_bad_league_settings_are_one_line_and_write_nothing(sets, message, tmp_path, tiny, capsys):
    out = tmp_path / "run"
    argv = ["train", "--paradigm", "league", "--timesteps", "256", "--out", str(out)]
    assert main([*argv, *[a for s in sets for a in ("--set", s)], *tiny]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not out.exists()


def test_league_settings_belong_to_the_league(tmp_path, tiny, capsys):
    argv = ["train", "--paradigm", "sct", "--timesteps", "64", "--out", str(tmp_path / "r")]
    assert main([*argv, "--set", "league_exploiters=2", *tiny]) == 2
    assert "league_exploiters is for the league paradigm" in capsys.readouterr().err


def test_a_killed_league_resumes_to_the_same_payoff_table_members_and_weights(watched_league, tmp_path):
    whole, _ = watched_league
    killed = tmp_path / "killed"
    shutil.copytree(whole, killed)
    killed_after(killed, KILLED_AFTER)
    for path in (killed / "league").glob("*@*"):  # members frozen after the kill's checkpoint are lost too
        if int(path.name.split("@")[1]) > KILLED_AFTER:
            shutil.rmtree(path)
    assert main(["train", "--resume", str(killed), "--no-progress", "--workers", "1"]) == 0
    mine, theirs = run_files(whole), run_files(killed)
    assert mine.keys() == theirs.keys()
    assert [name for name in mine if mine[name] != theirs[name]] == []
    assert any(name.startswith("league/") for name in mine)
    state = json.loads((killed / "checkpoints" / str(TURN * 6) / "state.json").read_text())
    assert state["league"]["payoff"]["games"]  # compared above, and not empty


def test_update_workers_change_nothing_a_reset_exploiter_included(watched_league, tmp_path):
    """Two processes train the updates (the worker's replicas of a reset exploiter must get its starting weights):
    every checkpoint and member is the one-process run's, bit for bit."""
    from selfplay.commands.train import train

    whole, _ = watched_league
    train(WATCHED, tmp_path / "two", progress=False, workers=2)
    mine, theirs = run_files(whole), run_files(tmp_path / "two")
    assert mine.keys() == theirs.keys()
    assert [name for name in mine if mine[name] != theirs[name]] == []
