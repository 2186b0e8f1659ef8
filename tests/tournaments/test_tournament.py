import json
import os
import pickle
import shutil
import signal
import subprocess
import sys
import time
import zipfile

import pandas as pd
import pytest

from selfplay.commands.cli import main
from tests.conftest import TINY
from tournaments.folder import TournamentRecord

QUICK = ["--seeds", "1", "--bootstrap", "20", "--no-progress"]


def test_tournament_end_to_end(runs, tmp_path, capsys):
    out = tmp_path / "t"
    assert main(["tournament", str(runs / "*"), "--anchors", "heuristic,random", "--out", str(out), *QUICK]) == 0
    ratings = pd.read_csv(out / "ratings.csv")
    expected = {
        "player",
        "run",
        "paradigm",
        "checkpoint_step",
        "elo",
        "bt",
        "ci_low",
        "ci_high",
        "nash_skill",
        "games",
        "win_rate",
    }
    assert expected <= set(ratings.columns)
    assert len(ratings) == 6  # sct red + blue, fot red + blue, two anchors
    assert (out / "crossplay.png").stat().st_size > 1000
    cross = pd.read_csv(out / "crossplay.csv", index_col=0)
    assert cross.loc["heuristic", "random"] > 0.5  # the scripted team beats random play
    matches = pd.read_csv(out / "matches.csv")
    assert len(matches) == 15 * 2  # 15 pairings, 1 seed, both legs
    assert set(matches["leg"]) == {0, 1}
    assert {
        "player_a",
        "player_b",
        "run_a",
        "step_a",
        "paradigm_a",
        "side_a",
        "seed",
        "return_a",
        "score_a",
        "steps",
    } <= set(matches.columns)
    assert "ratings.csv" in capsys.readouterr().out


def test_rerun_plays_nothing_and_new_run_plays_only_new_pairings(runs, tmp_path):
    out = tmp_path / "t"
    assert main(["tournament", str(runs / "sct"), "--anchors", "random", "--out", str(out), *QUICK]) == 0
    lines = (next(out.glob("matches_*.jsonl"))).read_text().splitlines()
    assert len(lines) == 3 * 2
    assert main(["tournament", str(runs / "sct"), "--anchors", "random", "--out", str(out), *QUICK]) == 0
    assert len(next(out.glob("matches_*.jsonl")).read_text().splitlines()) == 6
    assert (
        main(["tournament", str(runs / "sct"), str(runs / "fot"), "--anchors", "random", "--out", str(out), *QUICK])
        == 0
    )
    rows = [json.loads(x) for x in next(out.glob("matches_*.jsonl")).read_text().splitlines()]
    assert len(rows) == 10 * 2  # 5 players: 10 pairings; the first 3 were reused
    assert len({r["game"] for r in rows}) == len(rows)


@pytest.mark.slow
def test_killed_tournament_resumes_without_losing_or_duplicating(runs, tmp_path):
    out = tmp_path / "t"
    cmd = [
        sys.executable,
        "-m",
        "selfplay.commands.cli",
        "tournament",
        str(runs / "sct"),
        str(runs / "fot"),
        "--anchors",
        "heuristic,random,noop",
        "--seeds",
        "3",
        "--out",
        str(out),
        "--no-progress",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    table = None
    while time.time() < deadline:
        found = list(out.glob("matches_*.jsonl"))
        if found and len(found[0].read_text().splitlines()) >= 20:
            table = found[0]
            break
        time.sleep(0.1)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert table is not None
    before = len(table.read_text().splitlines())
    total = 21 * 3 * 2  # 7 players
    assert before < total
    with open(table, "a") as f:  # a write torn by the kill
        f.write('{"game": "torn')
    assert (
        main(
            [
                "tournament",
                str(runs / "sct"),
                str(runs / "fot"),
                "--anchors",
                "heuristic,random,noop",
                "--seeds",
                "3",
                "--out",
                str(out),
                "--bootstrap",
                "20",
                "--no-progress",
            ]
        )
        == 0
    )
    rows = [json.loads(x) for x in table.read_text().splitlines()]
    assert len(rows) == total and len({r["game"] for r in rows}) == total


def test_identical_checkpoints_score_about_half(runs, tmp_path):
    shutil.copytree(runs / "sct", runs / "sct_copy")
    out = tmp_path / "t"
    assert (
        main(
            [
                "tournament",
                str(runs / "sct"),
                str(runs / "sct_copy"),
                "--seeds",
                "3",
                "--out",
                str(out),
                "--bootstrap",
                "20",
                "--no-progress",
            ]
        )
        == 0
    )
    cross = pd.read_csv(out / "crossplay.csv", index_col=0)
    a = [c for c in cross.columns if c.startswith("sct@") and c.endswith(":red")][0]
    b = a.replace("sct@", "sct_copy@")
    assert cross.loc[a, b] == pytest.approx(0.5, abs=0.2)


class WritesAFile:
    """Unpickling this runs ``exec``, which writes a marker file."""

    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (exec, (f"open({self.path!r}, 'w').write('pwned')",))


def test_crafted_checkpoint_runs_nothing_and_is_rejected(runs, tmp_path, capsys):
    marker = tmp_path / "pwned.txt"
    target = next((runs / "sct" / "checkpoints").glob("64")) / "red_descender.zip"
    payload = pickle.dumps(WritesAFile(str(marker)))
    with zipfile.ZipFile(target, "w") as z:
        z.writestr("data", json.dumps({"policy_class": {":serialized:": payload.hex()}}))
        z.writestr("policy.pth", payload)
    assert main(["tournament", str(runs / "sct"), "--anchors", "random", "--out", str(tmp_path / "t"), *QUICK]) == 2
    err = capsys.readouterr().err
    assert "refusing policy.pth" in err and len(err.strip().splitlines()) == 1
    assert not marker.exists()


@pytest.mark.parametrize("damage", ["truncate", "garbage"])
def test_corrupt_zip_is_rejected(runs, tmp_path, capsys, damage):
    target = runs / "sct" / "checkpoints" / "64" / "red_attacker.zip"
    data = target.read_bytes()
    target.write_bytes(data[: len(data) // 2] if damage == "truncate" else b"not a zip at all")
    assert main(["tournament", str(runs / "sct"), "--anchors", "random", "--out", str(tmp_path / "t"), *QUICK]) == 2
    err = capsys.readouterr().err
    assert "corrupt or truncated" in err and len(err.strip().splitlines()) == 1


def test_bad_input(runs, tmp_path, capsys):
    cases = [
        ([str(tmp_path / "nothing" / "*")], "no runs match"),
        ([str(tmp_path / "missing")], "is not a selfplay run"),
        ([str(runs / "sct"), "--checkpoints", "999"], "no checkpoint at [999]"),
        ([str(runs / "sct"), "--anchors", "genius"], "unknown scripted player"),
        ([str(runs / "sct"), "--seeds", "0"], "--seeds must be positive"),
        ([str(runs / "sct"), "--checkpoints", "members"], "no run given is a league"),
    ]
    for argv, message in cases:
        assert main(["tournament", *argv, "--out", str(tmp_path / "t"), "--no-progress"]) == 2, argv
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1, (argv, err)
        assert not (tmp_path / "t").exists(), argv
    empty = runs / "empty"
    shutil.copytree(runs / "sct", empty)
    shutil.rmtree(empty / "checkpoints")
    assert main(["tournament", str(empty), "--out", str(tmp_path / "t")]) == 2
    assert "has no checkpoints" in capsys.readouterr().err


def test_a_run_given_twice_is_refused_before_any_game(runs, tmp_path, capsys):
    out = tmp_path / "t"
    for argv in (
        [str(runs / "sct"), str(runs / "sct")],
        [str(runs / "sct"), str(runs / "sct") + "/"],
        [str(runs / "sct"), "--anchors", "random,random"],
    ):
        assert main(["tournament", *argv, "--out", str(out), *QUICK]) == 2, argv
        err = capsys.readouterr().err
        assert "twice" in err and len(err.strip().splitlines()) == 1
        assert not out.exists()


def test_ratings_are_a_function_of_the_set_of_games(runs, tmp_path):
    out = tmp_path / "t"
    argv = [
        "tournament",
        str(runs / "sct"),
        "--anchors",
        "heuristic,random,noop",
        "--seeds",
        "2",
        "--out",
        str(out),
        "--bootstrap",
        "50",
        "--no-progress",
    ]
    assert main(argv) == 0
    ratings = (out / "ratings.csv").read_bytes()
    table = next(out.glob("matches_*.jsonl"))
    lines = table.read_text().splitlines()
    for order in (lines[::-1], lines[1::2] + lines[::2]):  # the same games, finished in other orders
        table.write_text("\n".join(order) + "\n")
        assert main(argv) == 0
        assert (out / "ratings.csv").read_bytes() == ratings


def test_incompatible_runs_are_refused(runs, tmp_path, capsys):
    racing = tmp_path / "racing"
    assert (
        main(
            [
                "train",
                "--env",
                "racing",
                "--timesteps",
                "32",
                "--out",
                str(racing),
                *TINY,
            ]
        )
        == 0
    )
    assert main(["tournament", str(runs / "sct"), str(racing), "--out", str(tmp_path / "t"), *QUICK]) == 2
    err = capsys.readouterr().err  # two envs: the error says how to split them
    assert err == (
        f"selfplay: error: runs of lander and racing: run one tournament per env, "
        f"e.g. selfplay tournament {runs / 'sct'}\n"
    )


def test_workers_play_the_same_games(runs, tmp_path):
    results = {}
    for workers in ("0", "2"):
        out = tmp_path / f"w{workers}"
        assert (
            main(
                [
                    "tournament",
                    str(runs / "sct"),
                    "--anchors",
                    "heuristic,random",
                    "--workers",
                    workers,
                    "--out",
                    str(out),
                    *QUICK,
                ]
            )
            == 0
        )
        rows = [json.loads(x) for x in next(out.glob("matches_*.jsonl")).read_text().splitlines()]
        results[workers] = {r["game"]: (r["score_a"], round(r["return_a"], 6)) for r in rows}
    assert results["0"] == results["2"]


def test_three_car_races_record_the_order_and_rate_with_plackett_luce(tmp_path, capsys):
    run = tmp_path / "racing3"
    assert (
        main(
            [
                "train",
                "--env",
                "racing",
                "--paradigm",
                "sct",
                "--timesteps",
                "32",
                "--out",
                str(run),
                "--set",
                "env_options.num_cars=3",
                *TINY,
            ]
        )
        == 0
    )
    out = tmp_path / "t"
    assert main(["tournament", str(run), "--anchors", "heuristic,noop", "--cars", "3", "--out", str(out), *QUICK]) == 0
    rows = [json.loads(x) for x in next(out.glob("matches_*.jsonl")).read_text().splitlines()]
    assert len(rows) == 10 * 3  # C(5, 3) groups, one seed, three grid rotations
    for r in rows:
        assert len(r["players"]) == 3 and sorted(r["grid"]) == [0, 1, 2] and min(r["places"]) == 1
    ratings = pd.read_csv(out / "ratings.csv").set_index("player")
    assert {"pl_mu", "pl_sigma", "pl_ordinal"} <= set(ratings.columns)
    assert ratings.loc["heuristic", "pl_mu"] > ratings.loc["noop", "pl_mu"]
    assert main(["tournament", str(run), "--cars", "2", "--out", str(tmp_path / "t2"), *QUICK]) == 2
    assert "obs_cars=2" in capsys.readouterr().err


# --- checkpoints that play identically --------------------------------------------------


def _lander_row(a, b, seed, leg, score_a, return_a, steps=100):
    return {
        "game": f"{a}|{b}|{seed}|{leg}",
        "seed": seed,
        "leg": leg,
        "steps": steps,
        "player_a": a,
        "player_b": b,
        "score_a": score_a,
        "return_a": return_a,
        "return_b": -return_a,
    }


def _race_row(players, seed, leg, places, progress, returns, steps=1000):
    n = len(players)
    return {
        "game": "|".join(players) + f"|{seed}|{leg}",
        "seed": seed,
        "leg": leg,
        "steps": steps,
        "players": players,
        "places": places,
        "finish": [-1] * n,
        "progress": progress,
        "returns": returns,
        "grid": [(i + leg) % n for i in range(n)],
    }


def _checkpoints(*steps, run="r", side="red"):
    from selfplay.run import Player

    return [Player(id=f"{run}@{s}:{side}", run=run, paradigm="sct", step=s, side=side) for s in steps]


def test_identical_players_needs_every_shared_game_to_end_the_same():
    from selfplay.run import scripted_player
    from tournaments.tournament import identical_players

    players = [*_checkpoints(0, 10, 20), scripted_player("random"), scripted_player("heuristic")]
    rows = []
    for seed in (1, 2):
        for leg in (0, 1):
            for p in ("r@0:red", "r@10:red", "r@20:red"):
                # r@20 scores like the others but its returns differ in one game: different play
                ret = 5.0 + seed + leg + (0.5 if p == "r@20:red" and seed == 2 and leg == 1 else 0.0)
                rows.append(_lander_row("heuristic", p, seed, leg, 1.0, ret))
                rows.append(_lander_row(p, "random", seed, leg, 0.5, 0.0))
    rows.append(_lander_row("r@0:red", "r@10:red", 1, 0, 1.0, 30.0))  # against each other: no counterpart, ignored
    rows.append(_lander_row("r@0:red", "r@10:red", 1, 1, 0.0, -7.0))
    games = pd.DataFrame(rows)
    assert identical_players(games, players) == [(["r@0:red", "r@10:red"], 8)]
    # a small rounding difference in a return is the same play; a different side of the run is another player
    games.loc[games["player_b"] == "r@10:red", "return_b"] += 1e-12
    assert identical_players(games, players) == [(["r@0:red", "r@10:red"], 8)]
    other_side = _checkpoints(0, 10, side="blue")
    blue = pd.DataFrame([_lander_row(p.id, "random", 1, 0, 0.5, 0.0) for p in other_side])
    assert identical_players(blue, [*other_side, *players]) == [(["r@0:blue", "r@10:blue"], 1)]
    # no shared game, no claim
    apart = pd.DataFrame(
        [_lander_row("r@0:red", "random", 1, 0, 0.5, 0.0), _lander_row("r@10:red", "random", 2, 0, 0.5, 0.0)]
    )
    assert identical_players(apart, players) == []


def test_identical_racers_are_matched_by_seed_grid_slot_and_opponents():
    from selfplay.run import scripted_player
    from tournaments.tournament import identical_players

    players = [*_checkpoints(0, 10, side="car"), scripted_player("heuristic"), scripted_player("noop")]
    rows = []
    for leg in range(3):
        for p in ("r@0:car", "r@10:car"):
            group = ["heuristic", "noop", p]  # the order plan_matches gives: by id
            places = [1, 3, 2] if leg < 2 else [1, 2, 3]
            rows.append(_race_row(group, 7, leg, places, [1.0, 0.02, 0.4 + 0.1 * leg], [900.0, -100.0, 300.0 + leg]))
    games = pd.DataFrame(rows)
    assert identical_players(games, players) == [(["r@0:car", "r@10:car"], 3)]
    games.at[5, "places"] = [1, 3, 2]  # r@10 beats noop in the last race, r@0 did not
    assert identical_players(games, players) == []


def test_tournament_warns_when_checkpoints_play_identically(runs, tmp_path, capsys):
    shutil.copytree(runs / "sct" / "checkpoints" / "64", runs / "sct" / "checkpoints" / "100")  # learned nothing
    out = tmp_path / "t"
    assert main(["tournament", str(runs / "sct"), "--checkpoints", "64,100", "--out", str(out), *QUICK]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    for side in ("red", "blue"):
        line = f"warning: checkpoints sct@64:{side} and sct@100:{side} play identically in every game"
        assert sum(w.startswith(line) for w in err) == 1, err
    assert all("not learned distinct behaviour" in w for w in err) and len(err) == 2
    assert [w.removeprefix("warning: ") for w in err] == TournamentRecord.load(out).warnings


def test_policies_of_an_older_action_layout_are_refused(tmp_path, capsys):
    run = tmp_path / "racing"
    assert (
        main(
            [
                "train",
                "--env",
                "racing",
                "--timesteps",
                "32",
                "--out",
                str(run),
                *TINY,
            ]
        )
        == 0
    )
    assert main(["tournament", str(run), "--anchors", "noop", "--out", str(tmp_path / "ok"), *QUICK]) == 0
    info = json.loads((run / "run.json").read_text())
    for record in info["policies"].values():  # as trained before the symmetric layout: gas and brake in [0, 1]
        record["action_space"]["low"] = [-1.0, 0.0, 0.0]
    (run / "run.json").write_text(json.dumps(info))
    capsys.readouterr()
    assert main(["tournament", str(run), "--anchors", "noop", "--out", str(tmp_path / "old"), *QUICK]) == 2
    err = capsys.readouterr().err
    assert "car policies act in Box [-1, 0, 0]..[1, 1, 1], these games take Box [-1, -1, -1]..[1, 1, 1]" in err
    assert len(err.strip().splitlines()) == 1
