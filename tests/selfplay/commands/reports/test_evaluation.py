import numpy as np
import pandas as pd

from selfplay.commands.reports.evaluation import Contender, episodes_table, plan_games
from selfplay.run import Player


def _contender(label, paradigm, steps=(0, 100)):
    players = tuple(Player(id=f"{label}@{s}:red", run=label, paradigm=paradigm, step=s, side="red") for s in steps)
    return Contender(label, paradigm, paradigm, players)


def test_seeds_of_one_paradigm_pool_and_only_meet_the_other_paradigm():
    cands = [_contender("sct_s0", "sct"), _contender("sct_s1", "sct"), _contender("fot_s0", "fot")]
    games = plan_games(cands, sessions=2, episodes=4, base_seed=0)
    pairs = {(g.labels[0], g.labels[1]) for g in games}
    assert pairs == {("sct_s0", "fot_s0"), ("sct_s1", "fot_s0")}
    assert len(games) == 2 * 2 * 4 and [g.episode for g in games] == list(range(16))
    first = [g for g in games if g.session == 0 and g.labels[0] == "sct_s0"]
    assert [g.spec.leg for g in first] == [0, 1, 0, 1]  # colours swap every other game...
    assert first[0].spec.seed == first[1].spec.seed != first[2].spec.seed  # ...on the same seed
    assert {g.spec.players[0].step for g in games if g.session == 1} == {100}


def test_single_contender_plays_the_opponent():
    from selfplay.run import scripted_player

    games = plan_games([_contender("a", "sct")], sessions=1, episodes=2, opponent=scripted_player("heuristic"))
    assert [g.labels for g in games] == [("a", "heuristic")] * 2


def test_episode_scores_follow_the_tournament_draw_rule():
    from types import SimpleNamespace

    from envs.registry import get_env

    band = 3.0
    env = SimpleNamespace(unwrapped=SimpleNamespace(draw_band=band, reward_mode="net"))
    rows = []
    for episode, net in enumerate([5.0, -5.0, band / 2]):
        places = get_env("lander").result(env, [net, -net], [{}, {}])["places"]  # the tournament's rule
        for k, (contender, sign, seat) in enumerate((("a", 1, "red_descender"), ("b", -1, "blue_descender"))):
            rows.append(
                {
                    "episode": episode,
                    "contender": contender,
                    "session": 0,
                    "checkpoint_step": 0,
                    "paradigm": contender,
                    "group": contender,
                    "opponent": "b" if contender == "a" else "a",
                    "seed": 0,
                    "side": seat.split("_")[0],
                    "seat": seat,
                    "t": 0,
                    "reward": sign * net,
                    "place": places[k],
                }
            )
    table = episodes_table(pd.DataFrame(rows)).set_index(["episode", "contender"])
    assert table.loc[(0, "a"), "score"] == 1.0 and table.loc[(0, "b"), "score"] == 0.0
    assert table.loc[(1, "a"), "score"] == 0.0
    assert table.loc[(2, "a"), "score"] == 0.5 == table.loc[(2, "b"), "score"]
    assert np.allclose(table["net_return"].groupby("episode").sum(), 0)


def test_every_contender_meets_the_opponent_every_session_and_the_anchors_at_the_last():
    from selfplay.run import scripted_player

    cands = [_contender("sct_s0:red", "sct"), _contender("sct_s0:blue", "sct"), _contender("fot_s0", "fot")]
    anchors = tuple(scripted_player(a) for a in ("heuristic", "noop", "random"))
    games = plan_games(cands, sessions=2, episodes=2, opponent=anchors[0], anchors=anchors)
    kinds = {(g.session, g.labels) for g in games}
    for session in (0, 1):
        assert {(session, (c.label, "heuristic")) for c in cands} <= kinds
        assert (session, ("sct_s0:red", "fot_s0")) in kinds and (session, ("sct_s0:red", "sct_s0:blue")) not in kinds
    assert {g.labels[1] for g in games if g.session == 0} == {"heuristic", "fot_s0"}  # anchors only at the last
    assert sum(g.labels[1] in ("noop", "random") for g in games) == 3 * 2 * 2
    assert len(games) == 2 * (2 + 3) * 2 + 3 * 2 * 2
