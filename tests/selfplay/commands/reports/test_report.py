import re
import shutil
import sys
from collections.abc import Callable
from pathlib import Path

import pandas as pd
import pytest

from envs.multilander import multilander as ml
from selfplay.commands.cli import main
from selfplay.commands.reports.evaluation import load_records
from tests.conftest import TINY
from tournaments.folder import TournamentRecord

TRAIN = ["--timesteps", "128", "--checkpoints", "0,128", *TINY]


WARNING = "checkpoints sct@0:red and sct@128:red play identically in every game they have in common"


def train_and_rate(root: Path) -> Path:
    """Two tiny lander runs (sct, fot) and a tiny tournament over them, in ``root``."""
    for paradigm in ("sct", "fot"):
        assert main(["train", "--paradigm", paradigm, "--out", str(root / paradigm), *TRAIN]) == 0
    assert (
        main(
            [
                "tournament",
                str(root / "sct"),
                str(root / "fot"),
                "--seeds",
                "1",
                "--bootstrap",
                "20",
                "--out",
                str(root / "tournament"),
                "--no-progress",
            ]
        )
        == 0
    )
    return root


def report_on(compared: Path, tournament: Path, out: Path) -> Path:
    """The report over the compared runs and ``tournament``, into ``out``."""
    code = main(
        [
            "report",
            str(compared / "sct"),
            str(compared / "fot"),
            "--tournament",
            str(tournament),
            "--episodes",
            "2",
            "--out",
            str(out),
            "--no-progress",
        ]
    )
    assert code == 0
    return out


def report_on_a_warned_tournament(compared: Path, root: Path) -> tuple[list, Path]:
    """The same report again, built afresh, over a copy of the tournament whose meta carries a warning; and the
    warnings the tournament had."""
    tournament = root / "tournament"
    shutil.copytree(compared / "tournament", tournament)
    record = TournamentRecord.load(tournament)
    before, record.warnings = record.warnings, [WARNING]
    record.save(tournament)
    return before, report_on(compared, tournament, root / "report")


def shared_jobs(items, folders) -> list[tuple[str, Callable, tuple]]:
    """The module's shared runs and reports, computed once for the tests that share them (tests/conftest.py)."""
    needed = {name for item in items if item.module is sys.modules[__name__] for name in item.fixturenames}
    if "compared" not in needed:  # report and warned_report need it too
        return []
    compared = folders.mktemp("compared")
    jobs = [("report: compared runs", train_and_rate, (compared,))]
    if "report" in needed:
        jobs.append(("report: report", report_on, (compared, compared / "tournament", compared / "report")))
    if "warned_report" in needed:
        jobs.append(("report: warned", report_on_a_warned_tournament, (compared, folders.mktemp("warned"))))
    return jobs


@pytest.fixture(scope="module")
def compared(shared) -> Path:
    """Two tiny lander runs (sct, fot) and a tiny tournament over them."""
    return shared.result("report: compared runs")


@pytest.fixture(scope="module")
def report(compared, shared) -> Path:
    return shared.result("report: report")


@pytest.fixture(scope="module")
def warned_report(compared, shared) -> Path:
    warnings, out = shared.result("report: warned")
    assert warnings == []  # sct and fot at their last checkpoints play differently
    return out


def test_one_run_is_evaluated_against_a_scripted_opponent(compared, tmp_path):
    out = tmp_path / "solo"
    assert main(["report", f"{compared / 'fot'}:red", "--episodes", "2", "--out", str(out), "--no-progress"]) == 0
    assert "against heuristic" in (out / "report.md").read_text()


def _error(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("selfplay: error:") and "\n" not in err
    return err


def test_bad_inputs_are_one_line_errors_and_write_nothing(compared, tmp_path, capsys):
    out = tmp_path / "bad"
    racing = tmp_path / "racing"
    assert (
        main(["train", "--env", "racing", "--paradigm", "sct", "--timesteps", "64", "--out", str(racing), *TINY]) == 0
    )
    capsys.readouterr()
    assert "run one report per env" in _error(capsys, ["report", str(compared / "sct"), str(racing), "--out", str(out)])
    other = tmp_path / "other_tournament"
    shutil.copytree(compared / "tournament", other)
    ratings = pd.read_csv(other / "ratings.csv")
    ratings = ratings[~ratings["run"].astype(str).str.endswith("fot")]
    ratings.to_csv(other / "ratings.csv", index=False)
    assert "does not match the runs" in _error(
        capsys, ["report", str(compared / "sct"), str(compared / "fot"), "--tournament", str(other), "--out", str(out)]
    )
    assert "not a tournament folder" in _error(
        capsys, ["report", str(compared / "sct"), "--tournament", str(compared / "sct"), "--out", str(out)]
    )
    empty = tmp_path / "empty"
    shutil.copytree(compared / "sct", empty)
    shutil.rmtree(empty / "checkpoints")
    assert "has no checkpoints" in _error(capsys, ["report", str(empty), "--out", str(out)])
    assert "is not a selfplay run" in _error(capsys, ["report", str(tmp_path), "--out", str(out)])
    assert "no runs match" in _error(capsys, ["report", str(tmp_path / "nothing*"), "--out", str(out)])
    assert "--episodes must be positive" in _error(
        capsys, ["report", str(compared / "sct"), "--episodes", "0", "--out", str(out)]
    )
    assert "given twice" in _error(capsys, ["report", str(compared / "sct"), str(compared / "sct"), "--out", str(out)])
    assert not out.exists()
    assert not list(tmp_path.glob(".tmp-bad-*"))


@pytest.mark.slow
def test_racing_report_has_race_statistics(tmp_path):
    for paradigm in ("sct", "single"):
        assert (
            main(
                [
                    "train",
                    "--env",
                    "racing",
                    "--paradigm",
                    paradigm,
                    "--out",
                    str(tmp_path / paradigm),
                    "--timesteps",
                    "64",
                    "--checkpoints",
                    "64",
                    *TINY,
                ]
            )
            == 0
        )
    out = tmp_path / "report"
    assert (
        main(
            [
                "report",
                str(tmp_path / "sct"),
                str(tmp_path / "single"),
                "--episodes",
                "2",
                "--out",
                str(out),
                "--no-progress",
            ]
        )
        == 0
    )
    races = pd.read_csv(out / "tables" / "races.csv")
    assert races.set_index("group")["races"].to_dict() == {"sct": 4, "single": 2}  # sct: both cars judged
    assert {"lap_completion", "lap_time_s", "mean_place", "overtakes_per_race", "place_1_share"} <= set(races.columns)
    assert (out / "figures" / "races.png").exists()


@pytest.mark.slow
def test_report_over_a_pixel_run_without_observation_columns(tmp_path):
    run = tmp_path / "cnn"
    assert (
        main(
            [
                "train",
                "--env",
                "racing",
                "--timesteps",
                "64",
                "--checkpoints",
                "64",
                "--out",
                str(run),
                "--set",
                "env_options.obs_type=pixels",
                "--set",
                "ppo.policy=CnnPolicy",
                "--set",
                "ppo.frame_stack=2",
                *TINY,
            ]
        )
        == 0
    )
    out = tmp_path / "report"
    assert (
        main(["report", str(run), "--opponent", "random", "--episodes", "2", "--out", str(out), "--no-progress"]) == 0
    )
    records = load_records(out / "records.parquet")
    assert records.filter(like="obs_").shape[1] == 0  # pixels are not recorded
    assert records.filter(like="z_").shape[1] == 16  # the actor's last layer (TINY: net_arch 16) after the CNN
    assert "against random" in (out / "report.md").read_text()


def test_run_labels_are_unique_even_for_same_named_folders(tmp_path):
    from selfplay.commands.reports.report import run_labels

    a, b, c = tmp_path / "sct" / "seed0", tmp_path / "fot" / "seed0", tmp_path / "fot" / "seed1"
    assert run_labels([a, b, c]) == ["sct/seed0", "fot/seed0", "fot/seed1"]
    assert run_labels([a, c]) == ["seed0", "seed1"]


@pytest.mark.slow
def test_one_sct_run_is_judged_on_both_sides_and_never_ranked_first(compared, tmp_path):
    out = tmp_path / "sct"
    assert main(["report", str(compared / "sct"), "--episodes", "2", "--out", str(out), "--no-progress"]) == 0
    md = (out / "report.md").read_text()
    summary = md.split("## Summary")[1].split("## ")[0]
    assert "Only one paradigm (sct) is compared, so no paradigm is ranked." in summary
    assert "sct:red" in summary and "sct:blue" in summary and " first" not in summary
    assert set(load_records(out / "records.parquet")["contender"]) >= {"sct:red", "sct:blue"}


def test_checkpoints_that_play_identically_are_flagged(compared, tmp_path):
    run = tmp_path / "still"
    shutil.copytree(compared / "fot", run)
    for zip_ in (run / "checkpoints" / "0").glob("*.zip"):  # the last checkpoint is the first one again
        shutil.copy(zip_, run / "checkpoints" / "128" / zip_.name)
    out = tmp_path / "report"
    assert main(["report", str(run), "--episodes", "2", "--out", str(out), "--no-progress"]) == 0
    warnings = (out / "report.md").read_text().split("**Warnings**")[1].split("## ")[0]
    assert "checkpoints at steps 0, 128 play identically in all 2 games against heuristic" in warnings


def test_a_mixture_run_is_judged_on_seen_and_held_out_strategies(tmp_path):
    run = tmp_path / "mixed"
    sets = ["--set", "pool=mixture", "--set", "pool_mixture=rammer,camper,default"]
    assert main(["train", "--paradigm", "fot", "--timesteps", "64", "--out", str(run), *sets, *TINY]) == 0
    out = tmp_path / "report"
    assert main(["report", str(run), "--episodes", "2", "--out", str(out), "--no-progress"]) == 0
    table = pd.read_csv(out / "tables" / "mixture_win_rates.csv")
    strategies = dict(zip(table["anchor"], table["strategies"]))
    assert strategies == {
        "heuristic": "held-out",
        "noop": "reference",
        "random": "reference",
        "rammer": "seen",
        "sniper": "held-out",
        "camper": "seen",
        "the mixture (seen)": "seen, pooled",
        "held-out strategies": "held-out, pooled",
    }
    pooled = table.set_index("anchor")
    assert pooled.at["the mixture (seen)", "games"] == pooled.loc[["rammer", "camper"], "games"].sum()
    assert pooled.at["held-out strategies", "wins"] == pooled.loc[["heuristic", "sniper"], "wins"].sum()
    assert "Against the mixture" in (out / "report.md").read_text()


# --- the shared reports, built once, when a test first asks -------------------------------


def test_report_end_to_end_with_every_image_embedded(report):
    pngs = sorted((report / "figures").glob("*.png"))
    names = {p.stem for p in pngs}
    assert {
        "inference_rewards",
        "head_to_head",
        "behaviour",
        "actions",
        "positions",
        "tsne",
        "cpd",
        "training",
        "ratings",
        "crossplay",
    } <= names
    page = (report / "report.html").read_text()
    embedded = re.findall(r"<img src='data:image/png;base64,([A-Za-z0-9+/=]+)'", page)
    assert len(embedded) == len(pngs)
    assert "src='figures/" not in page and 'src="http' not in page  # self-contained
    md = (report / "report.md").read_text()
    for p in pngs:
        assert f"figures/{p.name}" in md
    assert md.startswith("# selfplay report") and "## Summary" in md
    summary = md.split("## Summary")[1].split("**Warnings**")[0]
    answers = summary.strip().splitlines()
    # the user's questions first: each judged side against each anchor, its trend, which paradigm wins
    for side in ("sct:red", "sct:blue", "fot"):
        assert any(line.startswith("- Against the anchors") and f" {side} " in line for line in answers), side
    assert all(a in summary for a in ("noop (", "random (", "heuristic (", "95% CI"))
    assert "Head-to-head at the last checkpoint" in summary and "tournament rates" in summary
    assert " first" not in summary


def test_report_tables_are_csv_and_records_reload(report):
    tables = {p.stem for p in (report / "tables").glob("*.csv")}
    assert {
        "anchor_win_rates",
        "trends",
        "inference_rewards",
        "head_to_head",
        "reward_trend_fits",
        "behaviour",
        "behaviour_comparison",
        "cpd",
        "probes",
        "selective_neurons",
        "ratings",
        "paradigm_ratings",
        "elo_table",
        "training_curves",
    } <= tables
    rewards = pd.read_csv(report / "tables" / "inference_rewards.csv")  # against the heuristic, every session
    assert set(rewards["group"]) == {"sct", "fot"} and set(rewards["session"]) == {0, 1}
    assert rewards.set_index(["group", "session"])["n"].to_dict() == {
        ("sct", 0): 4,
        ("sct", 1): 4,
        ("fot", 0): 2,
        ("fot", 1): 2,
    }  # sct: both teams judged
    anchors = pd.read_csv(report / "tables" / "anchor_win_rates.csv")
    assert len(anchors) == 3 * 3 and set(anchors["anchor"]) == {"noop", "random", "heuristic"}
    assert (anchors["wins"] + anchors["draws"] + anchors["losses"] == anchors["games"]).all()
    assert ((anchors["ci_low"] <= anchors["win_rate"]) & (anchors["win_rate"] <= anchors["ci_high"])).all()
    records = load_records(report / "records.parquet")
    heads, yardstick, anchor_games = (
        2 * 2 * 2,
        2 * 3 * 2,
        3 * 2 * 2,
    )  # sct:red, sct:blue vs fot; 3 vs heuristic; noop, random
    assert records["episode"].nunique() == heads + yardstick + anchor_games
    assert len(records) == (heads + yardstick + anchor_games) * ml.MAX_CYCLES * 4  # games x steps x agents
    # latents: last session, games against the heuristic, the trained team's two seats
    assert records.filter(like="z_").notna().any(axis=1).sum() == 3 * 2 * ml.MAX_CYCLES * 2
    assert {"out_of_bounds", "crashed", "opponent_group", "leg"} <= set(records.columns)
    # zero-sum: per game, the two contenders' net returns cancel
    nets = records[records["role"] == "descender"].groupby(["episode", "contender"])["reward"].sum()
    assert nets.groupby("episode").sum().abs().max() < 1e-2 * nets.abs().max() + 1e-6
    elo = pd.read_csv(report / "tables" / "elo_table.csv")
    assert elo["Metric"].tolist()[:3] == ["Evaluation Rounds", "Update Rate (k)", "Episode Length (steps, mean)"]


@pytest.mark.slow(25)  # the first to ask builds the runs and both reports, early, so the others find them
def test_report_is_reproducible(report, warned_report):
    """A second build over the same runs evaluates the same games: the same records (the tournament, only
    read for its ratings and warnings, is not an input of the games)."""
    a = load_records(report / "records.parquet")
    b = load_records(warned_report / "records.parquet")
    pd.testing.assert_frame_equal(a, b)


def test_paradigm_ratings_count_only_the_compared_sides(report):
    ranking = pd.read_csv(report / "tables" / "paradigm_ratings.csv").set_index("paradigm")
    assert ranking.loc["sct", "players"] == 2  # both learning teams: sct's rating is not one side's
    assert ranking.loc["fot", "players"] == 1  # not fot's frozen blue team


def test_tournament_warnings_reach_the_report(warned_report):
    assert f"- Tournament: {WARNING}" in (warned_report / "report.md").read_text()
